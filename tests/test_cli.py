"""Every console script: --help exits 0; a bad argument exits 2 with one line on stderr, before anything is written."""

import json

import pytest

from lerobot_refertrack.bench import cli as bench_cli
from lerobot_refertrack.data import collect, mix, referqa
from lerobot_refertrack.sim import evaluate


def _exit(main, argv, capsys) -> tuple[int, str]:
    with pytest.raises(SystemExit) as e:
        main(argv)
    return e.value.code, capsys.readouterr().err


@pytest.mark.parametrize(
    "main, argv",
    [
        (collect.main, ["--num_episodes", "0"]),
        (collect.main, ["--workers", "0"]),
        (collect.main, ["--mix", "1:2"]),
        (collect.main, ["--mix", "a:b:c"]),
        (collect.main, ["--num_slots", "0"]),
        (referqa.main, ["--output", "x", "--num_images", "0"]),
        (referqa.main, ["--output", "x", "--image_size", "32"]),
        (mix.main, ["--nav", "/no/such/nav", "--qa", "/no/such/qa", "--output", "x"]),
        (evaluate.main, ["--baseline", "servo", "--n-episodes", "0"]),
        (evaluate.main, ["--baseline", "nobody"]),
        (evaluate.main, []),
        (bench_cli.main, []),
        (bench_cli.main, ["nope"]),
        (bench_cli.main, ["sim", "--steps", "0"]),
        (bench_cli.main, ["policy", "--histories", "4,x"]),
    ],
)
def test_bad_arguments_exit_2_with_one_line(main, argv, capsys):
    code, err = _exit(main, argv, capsys)
    assert code == 2 and len(err.strip().splitlines()) == 1 and "error:" in err and "Traceback" not in err


@pytest.mark.parametrize(
    "main, argv",
    [
        (collect.main, ["--help"]),
        (referqa.main, ["--help"]),
        (mix.main, ["--help"]),
        (evaluate.main, ["--help"]),
        (bench_cli.main, ["--help"]),
        (bench_cli.main, ["sim", "--help"]),
    ],
)
def test_help_exits_0(main, argv, capsys):
    code, _ = _exit(main, argv, capsys)
    assert code in (0, None) and capsys.readouterr().err == ""


def test_demo_cli(capsys):
    from lerobot_refertrack import demo

    assert _exit(demo.main, ["--help"], capsys)[0] in (0, None)
    code, err = _exit(demo.main, ["--policy-path", "x", "--task", "XX"], capsys)
    assert code == 2 and len(err.strip().splitlines()) == 1


def test_collect_writes_nothing_for_a_bad_size_and_names_the_folder_of_other_settings(tmp_path, capsys):
    out = tmp_path / "nav"
    code, err = _exit(collect.main, ["--output", str(out), "--image_size", "32"], capsys)
    assert code == 2 and "image_size" in err and not out.exists() and not collect.parts_dir(out).exists()
    # a collection started with other settings: the error names the folder to delete
    cfg = collect.CollectConfig(output=str(out), image_size=96, num_slots=4)
    parts = collect.parts_dir(out)
    parts.mkdir(parents=True)
    (parts / "settings.json").write_text(json.dumps(collect.check_resumable(cfg)))
    code, err = _exit(collect.main, ["--output", str(out), "--image_size", "128", "--num_slots", "4"], capsys)
    assert code == 2 and f"delete {parts}" in err and "image_size" in err
    assert collect.check_resumable(cfg)["image_size"] == 96  # the same settings resume
