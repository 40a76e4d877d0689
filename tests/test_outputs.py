"""Output files: checked before the work, written atomically, never half-written."""

import json
import resource
import subprocess
import sys

import pytest

from tenseg_gym import outputs
from tenseg_gym.cli import main


def test_atomic_write_replaces_only_when_complete(tmp_path):
    path = tmp_path / "result.json"
    outputs.write_json(path, {"good": 1})
    with pytest.raises(RuntimeError), outputs.atomic_path(path) as temporary:
        temporary.write_text('{"half": ')  # a writer that dies half way
        raise RuntimeError("crash")
    assert json.loads(path.read_text()) == {"good": 1}
    assert [p.name for p in tmp_path.iterdir()] == ["result.json"]  # no temporary left
    with pytest.raises(ValueError):
        outputs.write_json(path, {"x": float("nan")})  # JSON has no NaN
    assert json.loads(path.read_text()) == {"good": 1}


def _limit_file_size():
    resource.setrlimit(resource.RLIMIT_FSIZE, (1024, 1024))


def test_an_existing_json_survives_a_write_that_fails_half_way(tmp_path):
    """With a 1 KiB file-size limit (as on a full disk) the 170 KB paper JSON cannot be
    written: the command fails with a message and the earlier file is intact."""
    path = tmp_path / "paper.json"
    path.write_text('{"earlier": "result"}')
    done = subprocess.run(
        [sys.executable, "-m", "tenseg_gym.cli", "paper", "--out", str(tmp_path / "out"),
         "--json", str(path)],
        capture_output=True, text=True, preexec_fn=_limit_file_size,
    )  # fmt: skip
    assert done.returncode == 1, done.stderr
    assert f"{path}: could not be written" in done.stderr and "Traceback" not in done.stderr
    assert json.loads(path.read_text()) == {"earlier": "result"}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out", "paper.json"]


@pytest.mark.parametrize(
    "flag,value,message",
    [
        ("--csv", "{tmp}/blocker/x.csv", "a file is in the way"),
        ("--json", "{tmp}/folder/", "names a folder"),
        ("--plot", "{tmp}/blocker", "is a file, not a folder"),
    ],
)
def test_bench_checks_every_output_path_before_any_work(tmp_path, capsys, flag, value, message):
    (tmp_path / "blocker").write_text("a file")
    good = tmp_path / "good.json"
    args = ["bench", "--quick", "--json", str(good), flag, value.format(tmp=tmp_path)]
    if flag == "--json":
        args = ["bench", "--quick", flag, value.format(tmp=tmp_path)]
    assert main(args) == 2
    err = capsys.readouterr().err
    assert message in err and flag in err
    assert not good.exists()  # nothing ran, nothing was written


def test_paper_checks_its_outputs_first(tmp_path, capsys):
    (tmp_path / "blocker").write_text("a file")
    assert main(["paper", "--out", str(tmp_path / "blocker" / "out")]) == 2
    assert "--out" in capsys.readouterr().err
