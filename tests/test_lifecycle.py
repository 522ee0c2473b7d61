"""The LeRobot lifecycle, offline on CPU, through LeRobot's own tools:

lerobot-train --policy.type=refertrack on a small schema dataset -> from_pretrained gives bit-identical actions ->
--resume=true continues the run -> push_to_hub runs up to the upload call (only the upload itself is faked).
"""

from __future__ import annotations

import fnmatch
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import huggingface_hub
import pytest
import torch
from lerobot.datasets.lerobot_dataset import LeRobotDataset
from lerobot.policies.factory import make_pre_post_processors
from safetensors.torch import load_file

from lerobot_refertrack import schema
from lerobot_refertrack.policy.modeling_refertrack import RefertrackPolicy

sys.path.insert(0, str(Path(__file__).parent))
from schema_dataset import make_schema_dataset  # noqa: E402

REPO_ID = "local/refertrack_test"
NUM_SLOTS = 4
TRAIN_BIN = Path(sys.executable).parent / "lerobot-train"


def _train_args(root: Path, out: Path, steps: int) -> list[str]:
    return [
        "--policy.type=refertrack",
        "--policy.preset=tiny",
        f"--policy.num_slots={NUM_SLOTS}",
        "--policy.device=cpu",
        "--policy.push_to_hub=false",
        f"--dataset.repo_id={REPO_ID}",
        f"--dataset.root={root}",
        "--dataset.video_backend=pyav",
        f"--steps={steps}",
        "--batch_size=2",
        "--num_workers=0",
        "--save_freq=2",
        "--log_freq=1",
        f"--output_dir={out}",
        "--wandb.enable=false",
        "--seed=7",
    ]


def _run(args: list[str]) -> subprocess.CompletedProcess:
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "WANDB_MODE": "disabled", "OMP_NUM_THREADS": "1"}
    proc = subprocess.run([str(TRAIN_BIN), *args], env=env, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    return proc


@pytest.fixture(scope="module")
def dataset_root(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("ds") / "refertrack_test"
    make_schema_dataset(root, num_episodes=4, frames_per_episode=10, num_slots=NUM_SLOTS, qa_every=2)
    return root


@pytest.fixture(scope="module")
def trained(dataset_root, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("train") / "run"
    _run(_train_args(dataset_root, out, steps=4))
    return out


def _rollout_actions(model_dir: Path, dataset_root: Path, episode: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    """Streams one dataset episode through the saved processors and the policy: (T, 3) actions, (T,) slots."""
    policy = RefertrackPolicy.from_pretrained(model_dir)
    policy.eval()
    pre, post = make_pre_post_processors(policy.config, pretrained_path=str(model_dir))
    ds = LeRobotDataset(REPO_ID, root=dataset_root, episodes=[episode], video_backend="pyav")
    policy.reset()
    actions, slots = [], []
    with torch.no_grad():
        for i in range(len(ds)):
            item = ds[i]
            obs = {
                k: v.unsqueeze(0)
                for k, v in item.items()
                if k.startswith("observation.") and k not in schema.LABEL_KEYS
            }
            obs["task"] = [item["task"]]
            actions.append(post(policy.select_action(pre(obs))))
            slots.append(policy.last_output["slot"].clone())
    return torch.cat(actions), torch.cat(slots)


def test_train_writes_a_loadable_checkpoint(trained, dataset_root):
    model_dir = trained / "checkpoints" / "last" / "pretrained_model"
    names = {p.name for p in model_dir.iterdir()}
    assert {"config.json", "model.safetensors", "train_config.json", "policy_preprocessor.json"} <= names
    assert json.loads((model_dir / "config.json").read_text())["type"] == "refertrack"
    policy = RefertrackPolicy.from_pretrained(model_dir)
    saved = load_file(model_dir / "model.safetensors")
    for name, tensor in policy.state_dict().items():
        if name in saved:
            assert torch.equal(saved[name], tensor), name
    # training moved the weights away from the step-2 checkpoint
    earlier = load_file(trained / "checkpoints" / "000002" / "pretrained_model" / "model.safetensors")
    assert any(not torch.equal(earlier[k], saved[k]) for k in saved)


def test_refer_bench_reads_the_checkpoint_and_the_dataset(trained, dataset_root):
    import numpy as np

    from lerobot_refertrack.bench.refer import ReferBenchConfig, format_rows, refer_table

    model_dir = trained / "checkpoints" / "last" / "pretrained_model"
    rows = refer_table(ReferBenchConfig(str(model_dir), str(dataset_root), samples=24, batch_size=8, seed=3))
    by = {(r["group"], r["history"]): r for r in rows}
    cols = LeRobotDataset(REPO_ID, root=dataset_root).hf_dataset.with_format("numpy")
    idx = np.random.default_rng(3).choice(len(cols), size=24, replace=False)  # the bench's own draw
    n_valid = np.asarray(cols[schema.CATALOG_VALID_KEY])[idx].sum(-1)
    is_qa = np.asarray(cols[schema.SAMPLE_IS_QA_KEY]).reshape(-1)[idx] > 0.5
    for history in ("history", "no history"):
        nav, qa = by[("nav", history)], by[("qa", history)]
        assert (nav["n"], qa["n"]) == (int((~is_qa).sum()), int(is_qa.sum()))
        assert nav["chance"] == pytest.approx(float((1.0 / (n_valid[~is_qa] + 1)).mean()))
        assert all(0.0 <= r[c] <= 1.0 for r in rows for c in ("acc", "chance", "pred_no_exist", "pred_central"))
    for r in rows:  # a right answer is the central box where the target is it, and is not where it is not
        if r["group"].endswith("target is the most central"):
            assert r["pred_central"] >= r["acc"] - 1e-9
        if r["group"].endswith("target is not the most central") or r["group"].split(", ")[-1].startswith("... of"):
            assert r["pred_central"] + r["acc"] <= 1.0 + 1e-9
    for history in ("history", "no history"):  # the off-centre frames split by how the instruction names the target
        parts = [
            by.get((f"{k}, ... of which the target is {w}", history))
            for k in ("nav", "qa")
            for w in ("described", "the first seen")
        ]
        whole = [by.get((f"{k}, >=2 valid, target is not the most central", history)) for k in ("nav", "qa")]
        assert sum(p["n"] for p in parts if p) == sum(w["n"] for w in whole if w)
    wrong = [r for r in rows if r["history"] == "a distractor's track"]  # described nav frames only
    assert all(r["group"].startswith("nav") and "first seen" not in r["group"] for r in wrong)
    assert all(r["n"] <= by[(r["group"], "history")]["n"] for r in wrong)
    assert format_rows(rows).count("\n") == len(rows) + 1
    with pytest.raises(ValueError, match="samples must be >= 1"):
        ReferBenchConfig(str(model_dir), str(dataset_root), samples=0)


def test_from_pretrained_actions_are_bit_identical(trained, dataset_root, tmp_path):
    model_dir = trained / "checkpoints" / "last" / "pretrained_model"
    actions, slots = _rollout_actions(model_dir, dataset_root)
    assert actions.shape == (10, 3) and torch.isfinite(actions).all()
    # save again (policy + processors) and reload: the same actions to the bit
    policy = RefertrackPolicy.from_pretrained(model_dir)
    pre, post = make_pre_post_processors(policy.config, pretrained_path=str(model_dir))
    policy.save_pretrained(tmp_path / "again")
    pre.save_pretrained(tmp_path / "again")
    post.save_pretrained(tmp_path / "again")
    again, slots_again = _rollout_actions(tmp_path / "again", dataset_root)
    assert torch.equal(actions, again)
    assert torch.equal(slots, slots_again)


def test_resume_continues_the_run(trained, dataset_root):
    run = trained.parent / "resumed"
    shutil.copytree(trained, run, symlinks=True)  # `last` is a relative link
    cfg_path = run / "checkpoints" / "last" / "pretrained_model" / "train_config.json"
    _run([f"--config_path={cfg_path}", "--resume=true", "--steps=6", f"--output_dir={run}"])
    step = json.loads((run / "checkpoints" / "last" / "training_state" / "training_step.json").read_text())
    assert step["step"] == 6
    assert (run / "checkpoints" / "000006" / "pretrained_model" / "model.safetensors").exists()


def test_push_to_hub_up_to_the_upload(dataset_root, tmp_path, monkeypatch):
    """Runs lerobot-train in-process with push_to_hub on; only the calls that reach the Hub's servers are replaced."""
    from lerobot.scripts import lerobot_train

    hub = tmp_path / "hub"
    calls: list[str] = []

    def create_repo(self, repo_id, **kwargs):
        calls.append(f"create_repo:{repo_id}")
        return SimpleNamespace(repo_id=repo_id)

    def upload_folder(self, repo_id, folder_path, allow_patterns=None, ignore_patterns=None, **kwargs):
        calls.append(f"upload_folder:{repo_id}")
        for path in Path(folder_path).rglob("*"):
            rel = str(path.relative_to(folder_path))
            if path.is_file() and (allow_patterns is None or any(fnmatch.fnmatch(rel, p) for p in allow_patterns)):
                (hub / rel).parent.mkdir(parents=True, exist_ok=True)
                shutil.copy(path, hub / rel)
        return SimpleNamespace(repo_url=SimpleNamespace(url=f"https://huggingface.co/{repo_id}"))

    monkeypatch.setattr(huggingface_hub.HfApi, "create_repo", create_repo)
    monkeypatch.setattr(huggingface_hub.HfApi, "upload_folder", upload_folder)
    # the model card asks the Hub's server to validate its YAML header: a network call too
    monkeypatch.setattr(huggingface_hub.RepoCard, "validate", lambda self, repo_type=None: calls.append("validate"))
    args = _train_args(dataset_root, tmp_path / "run", steps=2)
    args = [a for a in args if not a.startswith("--policy.push_to_hub")]
    args += ["--policy.push_to_hub=true", "--policy.repo_id=someone/refertrack-tiny"]
    monkeypatch.setattr(sys, "argv", ["lerobot-train", *args])
    lerobot_train.train()

    assert calls.count("create_repo:someone/refertrack-tiny") == 3  # the policy, then its two processors
    names = {p.name for p in hub.iterdir()}
    assert {"config.json", "model.safetensors", "train_config.json", "README.md"} <= names
    assert {"policy_preprocessor.json", "policy_postprocessor.json"} <= names
    # what was uploaded is a complete model: it loads and acts like the local checkpoint
    local = tmp_path / "run" / "checkpoints" / "last" / "pretrained_model"
    a_hub, _ = _rollout_actions(hub, dataset_root, episode=0)
    a_local, _ = _rollout_actions(local, dataset_root, episode=0)
    assert torch.equal(a_hub, a_local)
