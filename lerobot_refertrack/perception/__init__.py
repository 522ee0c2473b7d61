"""Perception: person detectors (HOG, YOLO11, the simulator's model) with ByteTrack, and the indexed candidate catalog
the policy refers over."""
