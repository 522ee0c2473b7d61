"""Perception: person detections turned into the indexed candidate catalog the policy refers over."""
