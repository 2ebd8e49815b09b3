"""The command line: help, exit codes and one-line errors."""

from __future__ import annotations

import subprocess
import sys

from pipeline.cli import main


def test_help_lists_the_commands():
    result = subprocess.run([sys.executable, "-m", "pipeline", "--help"], capture_output=True, text=True)
    assert result.returncode == 0
    for command in ("config", "head"):
        assert command in result.stdout


def test_unknown_command_is_usage_error(capsys):
    assert main(["frobnicate"]) == 2
    assert "No such command" in capsys.readouterr().err


def test_bad_flame_model_path_is_one_line(tmp_path, capsys):
    code = main(["head", "export", "--out", str(tmp_path / "h.ply"), "--flame-model", str(tmp_path / "none.pkl")])
    assert code == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "none.pkl" in err and "not found" in err


class _TouchPayload:
    def __init__(self, target):
        self.target = target

    def __reduce__(self):
        import os

        return (os.system, (f"touch {self.target}",))


def test_malicious_flame_model_exits_2_and_its_payload_never_runs(tmp_path, capsys):
    import pickle

    target = tmp_path / "pwned"
    evil = tmp_path / "generic_model.pkl"
    evil.write_bytes(pickle.dumps({"v_template": _TouchPayload(target)}, protocol=2))
    code = main(["head", "export", "--out", str(tmp_path / "h.ply"), "--flame-model", str(evil)])
    assert code == 2
    assert "refused global" in capsys.readouterr().err
    assert not target.exists() and not (tmp_path / "h.ply").exists()
