"""The camera and the tracker in one process: each frame goes from the camera's grab thread straight to
the tracker, so 5 MP images never cross DDS when only the lines are wanted; so does the camera model.
Both nodes keep their names, parameters and services (`lprf_camera`, `lprf_tracker`); images are still
published to whoever subscribes to /lprf/image_raw.

    python -m lprf_tracker.composed --ros-args --params-file params.yaml"""

from __future__ import annotations

from lprf.node_main import run_nodes


def _compose():
    from lprf_camera.node import CameraNode

    from .node import TrackerNode

    tracker = TrackerNode(subscribe_images=False)
    camera = CameraNode()
    model = [None]

    def track(image, encoding, header):
        if camera.info is not model[0]:  # opened, or a new model by set_camera_info
            model[0] = camera.info
            tracker.set_camera_model(camera.info)
        tracker.track(image, encoding, header)

    camera.frame_consumer = track
    camera.laser_off_consumer = tracker.set_background
    return [camera, tracker]


def main(args=None):
    return run_nodes(_compose, "lprf_camera_tracker", threads=1, args=args)  # as each alone (see their main)


if __name__ == "__main__":
    raise SystemExit(main())
