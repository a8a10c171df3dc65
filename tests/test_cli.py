"""The lahnet command line."""

from __future__ import annotations

import subprocess
import sys

import pytest

import lahnet_rs as lr
from lahnet_rs.cli import main


def test_demo_voxelises_and_partitions(capsys):
    assert main(["demo", "--windows", "--points", "40000"]) == 0
    out = capsys.readouterr().out
    assert "voxel_downsample(0.025 m): 40000 ->" in out
    for scheme in lr.SCHEMES:
        assert scheme in out
    assert f"{lr.DEFAULT_SCHEME} (default)" in out


def test_bad_arguments_give_one_line(capsys):
    assert main(["demo", "--windows", "--voxel-size", "-1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("lahnet: error:") and "voxel_size" in err[0]


def test_version_and_entry_point():
    out = subprocess.run(
        [sys.executable, "-m", "lahnet_rs.cli", "--version"],
        capture_output=True,
        text=True,
        timeout=120,
        check=True,
    )
    assert out.stdout.strip() == f"lahnet {lr.__version__}"
    with pytest.raises(SystemExit):
        main(["--help"])
