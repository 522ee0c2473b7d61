"""``python -m lerobot_refertrack.expert.evaluate --set FIELD=VALUE``: OracleConfig overrides for ablations."""

import pytest

from lerobot_refertrack.expert.evaluate import main, parse_overrides


def test_overrides_take_the_fields_kind():
    cfg = parse_overrides(["end_holonomic=false", "end_range=1.5", "stuck_steps=7", "end_radii=1.4,2.0"])
    assert cfg.end_holonomic is False and cfg.end_range == 1.5 and cfg.stuck_steps == 7
    assert cfg.end_radii == (1.4, 2.0) and cfg.backup_holonomic is True  # the rest as the defaults


@pytest.mark.parametrize("pair", ["nope=1", "end_range", "end_holonomic=yes", "stuck_steps=1.5"])
def test_bad_overrides_exit_2_with_one_line(pair, capsys):
    with pytest.raises(SystemExit) as e:
        main(["--set", pair, "--limit", "1"])
    assert e.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert "Traceback" not in "\n".join(err) and pair.split("=")[0] in err[-1]
