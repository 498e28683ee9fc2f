"""Perception: camera / video frames → intergen22 skeletons (MediaPipe Pose), no zenoh.

``camera.CameraPoseSource`` is the ingest source; ``landmarks`` maps MediaPipe's 33 world
landmarks into intergen22 and needs only numpy. mediapipe itself is imported lazily and
normally runs in its own environment (docs/perception.md).
"""
