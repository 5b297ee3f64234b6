"""The camera node and its backends: OpenCV, pylon, an image folder, and the virtual LPRF (lprf_sim)."""
