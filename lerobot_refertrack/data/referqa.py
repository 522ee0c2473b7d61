"""Refer-QA synthesis: "which indexed box is the person described?", written as a LeRobotDataset.

The paper's recipe (REFERTRACK.md, Refer-QA synthesis): crop the bottom of a background image to a square, resize it
to 384x384, paste 2-3 captioned person crops at scales in [0.75, 1.5] without overlap, give each a random catalog id
in 0..K-1, and add one caption of a person who is not in the image, answered ``<NO_EXIST>`` (slot K, all-zero box).
The question is ``schema.REFER_QA_PROMPT`` with the caption.

Dataset layout: one episode per composite image; its frames are that image's questions (one per pasted person plus
the absent one), in a random order. The rows use exactly ``schema.dataset_features(K, image_size)``, like navigation
data: ``observation.sample.is_qa = 1``, action and state zero, the catalog holding the pasted boxes at their ids, the
answer in ``observation.target.slot`` / ``.box`` / ``.attributes``, the question as the task. Because the frames of an
episode are questions about one still image, the policy must not read ``observation.target.box`` history as TVBI on
QA rows (zero it there: a still image has no tracking history).

Sources: a SYNTH-PEDES folder (``--synth_pedes``) or, by default, people and scenes rendered by the ``evt_track``
simulator with captions generated from their attributes (``lerobot_refertrack.data.sim_source``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

from lerobot_refertrack import schema
from lerobot_refertrack.cli import ArgumentParser, checked
from lerobot_refertrack.data.captions import CAPTIONED_ATTRIBUTES, captioned_key
from lerobot_refertrack.data.dataset_io import prepare_output_root, publish, quiet_writer_logs
from lerobot_refertrack.data.sources import PersonCrop, PersonSource


@dataclass
class ReferQAConfig:
    num_slots: int = 20  # K: catalog rows; ids are drawn from 0..K-1, slot K is <NO_EXIST>
    image_size: int = 384  # side of the stored frames (384 as the paper; 128 for CPU setups)
    canvas_size: int = 384  # side of the composite before resizing to image_size (the paper's 384)
    persons_range: tuple[int, int] = (2, 3)  # number of people pasted per image (inclusive)
    scale_range: tuple[float, float] = (0.75, 1.5)  # person scale relative to the base size
    crowded_max_scale: float = 1.0  # scale cap with 3+ people (as the reference code: 3 at 1.5 cannot fit side by side)
    base_size_frac: tuple[float, float] = (1 / 3, 2 / 3)  # base person (width, height) as fractions of the canvas
    place_tries: int = 100  # random placements tried per person before the layout is redrawn
    layout_tries: int = 100  # layouts tried per image before the image is given up (an error)
    add_negative: bool = True  # add one caption of an absent person, answered <NO_EXIST>
    # ours (the paper draws people at random): chance that an image's people, the absent one included, are near
    # copies of one anchor person, each differing from it in 1..alike_max_diff captioned attributes and from each
    # other in at least one, so the caption must be read whole (DT's distractors share attributes with the target).
    # Needs a source with ``attributes_of`` (the simulator's).
    alike_prob: float = 0.0
    alike_max_diff: int = 2  # most captioned attributes (captions.CAPTIONED_ATTRIBUTES) an alike person changes
    alike_tries: int = 20_000  # identities drawn per alike image before it is an error
    fps: int = 10  # the dataset's fps (the navigation data's, so both read alike)
    seed: int = 0  # seed of the whole synthesis; image i uses rng (seed, i)
    repo_id: str = "local/refertrack_referqa"  # LeRobot repo id written into the metadata

    def __post_init__(self) -> None:
        lo, hi = self.persons_range
        if not 1 <= lo <= hi:
            raise ValueError(f"persons_range must be (lo, hi) with 1 <= lo <= hi, got {self.persons_range}")
        if hi > self.num_slots:
            raise ValueError(f"persons_range max {hi} exceeds num_slots {self.num_slots}")
        if not 0 < self.scale_range[0] <= self.scale_range[1]:
            raise ValueError(f"scale_range must be (lo, hi) with 0 < lo <= hi, got {self.scale_range}")
        if not 0.0 <= self.alike_prob <= 1.0:
            raise ValueError(f"alike_prob must be in [0, 1], got {self.alike_prob}")
        if not 1 <= self.alike_max_diff <= len(CAPTIONED_ATTRIBUTES):
            raise ValueError(
                f"alike_max_diff must be in [1, {len(CAPTIONED_ATTRIBUTES)}] (captioned attributes), "
                f"got {self.alike_max_diff}"
            )


@dataclass
class Query:
    caption: str  # the described person
    slot: int  # the answer: catalog row, or num_slots for <NO_EXIST>
    box: np.ndarray  # (4,) float32 normalized xyxy, zeros for <NO_EXIST>
    attributes: np.ndarray  # (A,) int64, -1 unknown


@dataclass
class Composite:
    image: np.ndarray  # (S, S, 3) uint8 at canvas size
    boxes: np.ndarray  # (K, 4) float32 catalog boxes (normalized xyxy), zero rows are padding
    valid: np.ndarray  # (K,) float32
    queries: list[Query] = field(default_factory=list)


def bottom_square_crop(image: np.ndarray, size: int, rng: np.random.Generator) -> np.ndarray:
    """The bottom square of ``image`` (at a random horizontal offset), resized to ``size`` x ``size``."""
    h, w = image.shape[:2]
    side = min(h, w)
    x0 = int(rng.integers(0, w - side + 1))
    crop = image[h - side :, x0 : x0 + side]
    interp = cv2.INTER_AREA if side > size else cv2.INTER_LINEAR
    return cv2.resize(crop, (size, size), interpolation=interp)


def boxes_overlap(a: np.ndarray, b: np.ndarray) -> bool:
    """True when two pixel xyxy boxes share any area."""
    return bool(a[0] < b[2] and b[0] < a[2] and a[1] < b[3] and b[1] < a[3])


def place_boxes(sizes: list[tuple[int, int]], canvas: int, tries: int, rng: np.random.Generator) -> list | None:
    """Non-overlapping top-left positions for (w, h) rectangles inside the canvas, or None when tries run out."""
    placed: list[np.ndarray] = []
    for w, h in sizes:
        if w > canvas or h > canvas:
            return None
        for _ in range(tries):
            x, y = int(rng.integers(0, canvas - w + 1)), int(rng.integers(0, canvas - h + 1))
            box = np.array([x, y, x + w, y + h])
            if not any(boxes_overlap(box, other) for other in placed):
                placed.append(box)
                break
        else:
            return None
    return placed


def paste(canvas: np.ndarray, crop: PersonCrop, box: np.ndarray) -> np.ndarray:
    """Pastes ``crop`` resized into pixel ``box``; returns the pixel box of the person's pixels inside it."""
    x1, y1, x2, y2 = (int(v) for v in box)
    rgb = cv2.resize(crop.rgb, (x2 - x1, y2 - y1), interpolation=cv2.INTER_AREA)
    if crop.mask is None:
        canvas[y1:y2, x1:x2] = rgb
        return np.array([x1, y1, x2, y2], dtype=np.float64)
    mask = cv2.resize(crop.mask.astype(np.uint8), (x2 - x1, y2 - y1), interpolation=cv2.INTER_NEAREST) > 0
    region = canvas[y1:y2, x1:x2]
    region[mask] = rgb[mask]
    ys, xs = np.nonzero(mask)
    if not len(xs):
        return np.array([x1, y1, x2, y2], dtype=np.float64)
    return np.array([x1 + xs.min(), y1 + ys.min(), x1 + xs.max() + 1, y1 + ys.max() + 1], dtype=np.float64)


def distinct_picks(source: PersonSource, need: int, rng: np.random.Generator) -> list[int]:
    """``need`` person indices of distinct identities, drawn at random."""
    picks: list[int] = []
    seen_ids: set[int] = set()
    for _ in range(need * 50):
        i = int(rng.integers(source.num_persons))
        if source.identity(i) not in seen_ids:
            picks.append(i)
            seen_ids.add(source.identity(i))
        if len(picks) == need:
            return picks
    raise ValueError(f"the source has fewer than {need} distinct identities; Refer-QA needs {need} per image")


def alike_picks(source: PersonSource, need: int, rng: np.random.Generator, config: ReferQAConfig) -> list[int]:
    """``need`` person indices: a random anchor, then people whose captioned attributes differ from the anchor's in
    1..``alike_max_diff`` places and from every other pick's in at least one (no two share a caption)."""
    if not hasattr(source, "attributes_of"):
        raise ValueError(
            f"alike_prob={config.alike_prob} needs a person source with attributes_of (the simulator's); "
            f"{type(source).__name__} has captions only"
        )
    anchor = int(rng.integers(source.num_persons))
    keys = [captioned_key(source.attributes_of(anchor))]
    picks, seen_ids = [anchor], {source.identity(anchor)}
    for _ in range(config.alike_tries):
        if len(picks) == need:
            return picks
        i = int(rng.integers(source.num_persons))
        key = captioned_key(source.attributes_of(i))
        diff = sum(a != b for a, b in zip(key, keys[0]))
        if 1 <= diff <= config.alike_max_diff and key not in keys and source.identity(i) not in seen_ids:
            picks.append(i)
            keys.append(key)
            seen_ids.add(source.identity(i))
    if len(picks) == need:
        return picks
    raise ValueError(
        f"found {len(picks)} of {need} alike people in {config.alike_tries} draws (alike_max_diff="
        f"{config.alike_max_diff}); raise alike_tries or alike_max_diff"
    )


def compose(source: PersonSource, rng: np.random.Generator, config: ReferQAConfig) -> Composite:
    """One composite image with its questions (module docstring). Raises when no layout fits in the tries."""
    c = config
    n = int(rng.integers(c.persons_range[0], c.persons_range[1] + 1))
    need = n + int(c.add_negative)
    alike = c.alike_prob > 0 and rng.uniform() < c.alike_prob
    picks = alike_picks(source, need, rng, c) if alike else distinct_picks(source, need, rng)
    seen_ids = {source.identity(i) for i in picks}
    crops = [source.person(i, rng) for i in picks]
    if c.add_negative:  # the absent person's caption must not also describe someone present
        present = {crop.caption for crop in crops[:n]}
        for _ in range(50):
            if crops[n].caption not in present:
                break
            i = int(rng.integers(source.num_persons))
            if source.identity(i) not in seen_ids:
                crops[n] = source.person(i, rng)
        else:
            raise ValueError(f"no absent-person caption differs from the present ones ({sorted(present)})")
    background = source.background(int(rng.integers(source.num_backgrounds)), rng)
    image = bottom_square_crop(background, c.canvas_size, rng)
    base_w, base_h = c.base_size_frac[0] * c.canvas_size, c.base_size_frac[1] * c.canvas_size
    for _ in range(c.layout_tries):
        hi = min(c.scale_range[1], c.crowded_max_scale) if n >= 3 else c.scale_range[1]
        scales = rng.uniform(c.scale_range[0], max(hi, c.scale_range[0]), n)
        sizes = [(max(2, int(base_w * s)), max(2, int(base_h * s))) for s in scales]
        placed = place_boxes(sizes, c.canvas_size, c.place_tries, rng)
        if placed is not None:
            break
    else:
        raise RuntimeError(f"no non-overlapping layout of {n} persons found in {c.layout_tries} tries; lower scales")
    ids = rng.choice(c.num_slots, size=n, replace=False)
    boxes = np.zeros((c.num_slots, 4), dtype=np.float32)
    valid = np.zeros(c.num_slots, dtype=np.float32)
    queries = []
    for crop, box, slot in zip(crops[:n], placed, ids):
        person_box = paste(image, crop, box) / c.canvas_size
        boxes[slot] = person_box
        valid[slot] = 1.0
        queries.append(Query(crop.caption, int(slot), person_box.astype(np.float32), crop.attributes))
    if c.add_negative:
        neg = crops[n]
        queries.append(Query(neg.caption, c.num_slots, np.zeros(4, dtype=np.float32), neg.attributes))
    order = rng.permutation(len(queries))
    return Composite(image=image, boxes=boxes, valid=valid, queries=[queries[i] for i in order])


def qa_frames(composite: Composite, config: ReferQAConfig) -> list[dict]:
    """The dataset frames of one composite (one per question), in ``schema.dataset_features`` layout."""
    c = config
    img = composite.image
    if c.image_size != c.canvas_size:
        interp = cv2.INTER_AREA if c.image_size < c.canvas_size else cv2.INTER_LINEAR
        img = cv2.resize(img, (c.image_size, c.image_size), interpolation=interp)
    track_id = np.where(composite.valid > 0, np.arange(c.num_slots), -1).astype(np.int64)
    frames = []
    for q in composite.queries:
        frames.append(
            {
                schema.IMAGE_KEY: img,
                schema.STATE_KEY: np.zeros(3, dtype=np.float32),
                schema.CATALOG_BOXES_KEY: schema.catalog_boxes_flat(composite.boxes),  # (4K,)
                schema.CATALOG_VALID_KEY: composite.valid,
                schema.CATALOG_TRACK_ID_KEY: track_id,
                schema.TARGET_SLOT_KEY: np.array([q.slot], dtype=np.int64),
                schema.TARGET_BOX_KEY: q.box,
                schema.TARGET_ATTRS_KEY: np.asarray(q.attributes, dtype=np.int64),
                schema.TVBI_BOX_KEY: np.zeros(4, dtype=np.float32),  # a still image has no history
                # unknown: a still image has no floor plan
                schema.FREE_SPACE_KEY: np.full(schema.FREE_SPACE_COLUMNS, -1, np.float32),
                schema.SAMPLE_IS_QA_KEY: np.ones(1, dtype=np.float32),
                schema.ACTION_KEY: np.zeros(3, dtype=np.float32),
                schema.TASK_KEY: schema.REFER_QA_PROMPT.format(caption=q.caption),
            }
        )
    return frames


@quiet_writer_logs()
def write_referqa(
    source: PersonSource, root: str | Path, num_images: int, config: ReferQAConfig, overwrite: bool = False
) -> Path:
    """Synthesizes ``num_images`` composites into a LeRobotDataset at ``root``, published only when complete."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    if num_images < 1:
        raise ValueError(f"num_images must be >= 1, got {num_images}")
    root = Path(root)
    features = schema.dataset_features(config.num_slots, config.image_size)
    staging = prepare_output_root(root, features, overwrite)
    ds = LeRobotDataset.create(config.repo_id, config.fps, features, root=staging, use_videos=True)
    questions = 0
    with tqdm(total=num_images, desc="refer-qa", unit="img") as bar:
        for i in range(num_images):
            rng = np.random.default_rng([config.seed, i])
            for frame in qa_frames(compose(source, rng, config), config):
                ds.add_frame(frame)
                questions += 1
            ds.save_episode()
            bar.update(1)
            bar.set_postfix(questions=questions)
    ds.finalize()
    publish(staging, root)
    return root


def main(argv: list[str] | None = None) -> None:
    p = ArgumentParser(prog="refertrack-referqa", description=__doc__.split("\n")[0])
    p.add_argument("--output", required=True, help="dataset root to write (published only when complete)")
    p.add_argument("--num_images", type=int, default=1000, help="composite images (each gives 3-4 questions)")
    p.add_argument("--synth_pedes", default=None, help="a SYNTH-PEDES folder; default: people from the simulator")
    p.add_argument("--captions", default=None, help="caption JSON (default: <synth_pedes>/synthpedes-dataset.json)")
    p.add_argument("--backgrounds", default=None, help="background image folder (default: <synth_pedes>/backgrounds)")
    p.add_argument("--image_size", type=int, default=ReferQAConfig.image_size, help="stored frame side (px)")
    p.add_argument("--num_slots", type=int, default=ReferQAConfig.num_slots, help="catalog rows K")
    p.add_argument("--seed", type=int, default=0)
    d = ReferQAConfig
    p.add_argument("--persons_range", type=int, nargs=2, default=d.persons_range, metavar=("LO", "HI"))
    p.add_argument("--scale_range", type=float, nargs=2, default=d.scale_range, metavar=("LO", "HI"))
    p.add_argument("--crowded_max_scale", type=float, default=d.crowded_max_scale, help="scale cap with 3+ people")
    p.add_argument("--alike_prob", type=float, default=d.alike_prob, help="chance an image's people are alike")
    p.add_argument(
        "--alike_max_diff", type=int, default=d.alike_max_diff, help="captioned attributes an alike person changes"
    )
    p.add_argument("--repo_id", default=d.repo_id)
    p.add_argument("--overwrite", action="store_true", help="replace an existing dataset with the same schema")
    args = p.parse_args(argv)
    from lerobot_refertrack.sim.env import MIN_IMAGE_SIZE

    if args.num_images < 1:
        p.error(f"--num_images must be >= 1, got {args.num_images}")
    if args.image_size < MIN_IMAGE_SIZE:
        p.error(f"--image_size must be >= {MIN_IMAGE_SIZE} px (the navigation data's minimum), got {args.image_size}")
    config = checked(
        p,
        lambda: ReferQAConfig(
            num_slots=args.num_slots,
            image_size=args.image_size,
            seed=args.seed,
            repo_id=args.repo_id,
            persons_range=tuple(args.persons_range),
            scale_range=tuple(args.scale_range),
            crowded_max_scale=args.crowded_max_scale,
            alike_prob=args.alike_prob,
            alike_max_diff=args.alike_max_diff,
        ),
    )
    if args.synth_pedes:
        from lerobot_refertrack.data.sources import SynthPedesSource

        source = checked(p, lambda: SynthPedesSource(args.synth_pedes, args.captions, args.backgrounds))
    else:
        from lerobot_refertrack.data.sim_source import SimPersonSource

        source = SimPersonSource(seed=args.seed)
    out = write_referqa(source, args.output, args.num_images, config, overwrite=args.overwrite)
    print(f"wrote {args.num_images} Refer-QA images to {out}")


if __name__ == "__main__":
    main()
