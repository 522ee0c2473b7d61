"""Test helpers for the data tools: a tiny folder in the SYNTH-PEDES layout."""

import json

import cv2
import numpy as np

COLORS = [(255, 0, 0), (0, 255, 0), (0, 0, 255), (255, 255, 0), (0, 255, 255)]


def make_synth_pedes(root, n=5):
    """A tiny folder in the SYNTH-PEDES layout: n single-colour people, two backgrounds, a caption JSON."""
    (root / "Part1").mkdir(parents=True)
    (root / "backgrounds").mkdir()
    entries = []
    for i in range(n):
        img = np.full((64, 32, 3), COLORS[i % len(COLORS)], dtype=np.uint8)
        cv2.imwrite(str(root / "Part1" / f"{i}.jpg"), img[..., ::-1])
        entries.append({"id": i, "file_path": f"Part1/{i}.jpg", "captions": [f"A person number {i}."]})
    for j in range(2):
        cv2.imwrite(str(root / "backgrounds" / f"bg{j}.png"), np.full((300, 500, 3), 40 * j, dtype=np.uint8))
    (root / "synthpedes-dataset.json").write_text(json.dumps(entries))
    return root
