"""Camera node backends and the virtual LPRF (lprf_camera.sim)."""
