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


def test_without_torch_registration_works_and_the_rest_says_what_to_install(tmp_path):
    """torch is optional: with it missing, register with the bundled weights works, and the
    torch network and `lahnet train` fail with the extra to install."""
    code = (
        "import sys\n"
        "sys.modules['torch'] = None  # import torch now fails as if it were not installed\n"
        "import numpy as np, lahnet_rs as lr\n"
        "from lahnet_rs.cli import main\n"
        "room = lr.data.synthetic_room(40_000, seed=1)\n"
        "assert np.abs(lr.register(room, room + 0.3).transform[:3, 3] - 0.3).max() < 0.02\n"
        "try:\n"
        "    lr.LAHNet\n"
        "    raise SystemExit('LAHNet without torch')\n"
        "except ModuleNotFoundError as e:\n"
        "    assert e.name == 'torch' and \"lahnet-rs[torch]\" in str(e), e\n"
        f"assert main(['train', '--out', {str(tmp_path / 'run')!r}]) == 2\n"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert "lahnet: error: this command needs PyTorch" in r.stderr
    assert "lahnet-rs[torch]" in r.stderr


def test_core_help_and_cpu_registration_do_not_import_torch():
    """The geometry / estimation API, ``lahnet --help``, the config and ``register`` with
    the bundled (convolution-only) weights on the CPU work without loading torch."""
    code = (
        "import sys, numpy as np, lahnet_rs as lr\n"
        "p = np.random.default_rng(0).uniform(size=(300, 3)).astype(np.float32)\n"
        "lr.partition(p, 16); lr.knn(p, p, 2); lr.voxel_downsample(p, 0.1)\n"
        "c = np.stack([np.arange(300)] * 2, 1); lr.ransac(p, p, c, max_iterations=100)\n"
        "from lahnet_rs import cli\n"
        "try:\n"
        "    cli.main(['--help'])\n"
        "except SystemExit:\n"
        "    pass\n"
        "assert 'torch' not in sys.modules, 'torch was imported'\n"
        "assert lr.LAHNetConfig().out_channels == 32\n"
        "room = lr.data.synthetic_room(40_000, seed=1)\n"
        "reg = lr.register(room, room + 0.3)\n"
        "assert np.abs(reg.transform[:3, 3] - 0.3).max() < 0.02, reg.transform\n"
        "assert 'torch' not in sys.modules, 'register imported torch'\n"
        "assert lr.LAHNet is not None and 'torch' in sys.modules\n"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr


def test_shipped_configs_load_by_name():
    from lahnet_rs.train_config import TrainConfig, config_names, find_config, load_config

    assert {"synthetic-3dmatch", "dev-finetune"} <= set(config_names())
    for name in config_names():
        TrainConfig.from_dict(load_config(name))  # every shipped config is valid
    assert find_config("configs/dev-finetune.yaml") == find_config("dev-finetune")
    with pytest.raises(ValueError, match="shipped configs"):
        find_config("no-such-config")


def test_docs_ship_with_the_package(capsys):
    """`lahnet docs` reads the pages inside the package; the README links to no file."""
    import re
    from pathlib import Path

    from lahnet_rs.docs_index import pages

    names = pages()
    assert {"evaluation", "training", "errors", "results", "model-card"} <= set(names)
    assert main(["docs"]) == 0
    assert "evaluation" in capsys.readouterr().out
    assert main(["docs", "Evaluation"]) == 0
    assert capsys.readouterr().out == names["evaluation"].read_text(encoding="utf-8")
    assert main(["docs", "errors", "--path"]) == 0
    assert Path(capsys.readouterr().out.strip()) == names["errors"]
    assert main(["docs", "no-such-page"]) == 2
    assert "pages: datasets" in capsys.readouterr().err
    # every figure a page shows lies beside it, so the installed pages are whole
    for path in names.values():
        for target in re.findall(r"!\[[^\]]*\]\(([^)]+)\)", path.read_text(encoding="utf-8")):
            assert (path.parent / target).is_file(), f"{path.name} shows missing {target}"
    readme = Path(__file__).resolve().parents[1] / "README.md"
    if readme.is_file():  # a source checkout: links there must not be relative paths
        links = re.findall(r"\]\(([^)]+)\)", readme.read_text(encoding="utf-8"))
        assert all(re.match(r"https?://", t) for t in links), links
