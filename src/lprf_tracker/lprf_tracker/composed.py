"""The camera and the tracker in one process: each frame goes from the camera's grab thread straight to
the tracker, so 5 MP images never cross DDS when only the lines are wanted. Both nodes keep their names,
parameters and services (`lprf_camera`, `lprf_tracker`); images are still published to whoever
subscribes to /lprf/image_raw.

    python -m lprf_tracker.composed --ros-args --params-file params.yaml"""
from __future__ import annotations

from lprf.node_main import run_nodes


def _compose():
    from lprf_camera.node import CameraNode

    from .node import TrackerNode
    tracker = TrackerNode(subscribe_images=False)
    camera = CameraNode()
    camera.frame_consumer = tracker.track
    camera.laser_off_consumer = tracker.set_background
    return [camera, tracker]


def main(args=None):
    return run_nodes(_compose, "lprf_camera_tracker", threads=4, args=args)


if __name__ == "__main__":
    raise SystemExit(main())
