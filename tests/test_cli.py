import subprocess
import sys

import yaml

from conftest import tiny_params_dict


def zstl(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "zstl.cli", *args], capture_output=True, text=True, cwd=cwd)


def test_bad_params_exit_cleanly_without_writing(tmp_path):
    raw = tiny_params_dict()
    raw["w_coll"] = -1
    (tmp_path / "params.yaml").write_text(yaml.safe_dump(raw))
    out = zstl("generate", "--params", str(tmp_path / "params.yaml"), "--out", str(tmp_path / "gen"), "--metrics", str(tmp_path / "m.json"))
    assert out.returncode == 2
    assert "error: w_coll must be >= 0.0, got -1" in out.stderr
    assert "Traceback" not in out.stderr
    assert not (tmp_path / "gen").exists()


def test_check_params_confirms_a_valid_file_and_refuses_a_key_no_stage_reads(tmp_path):
    raw = tiny_params_dict()
    path = tmp_path / "params.yaml"
    path.write_text(yaml.safe_dump(raw))
    out = zstl("check-params", "--params", str(path))
    assert out.returncode == 0 and out.stdout == f"{path}: ok\n", out.stderr
    raw["new_key"] = 3  # what `dvc exp run -S +new_key=3` adds
    path.write_text(yaml.safe_dump(raw))
    out = zstl("check-params", "--params", str(path))
    assert out.returncode == 2 and out.stderr == "error: unknown key(s) in params: new_key\n"


def test_corrupt_shard_exit_names_the_file(tmp_path, tiny_dataset):
    bad = tmp_path / "main"
    bad.mkdir()
    (bad / "shard-00000.parquet").write_bytes(b"PAR1 not really")
    out = zstl("split", "--params", str(tiny_dataset["params"]), "--data", str(bad), "--out", str(tmp_path / "split"), "--metrics", str(tmp_path / "s.json"))
    assert out.returncode == 2 and "shard-00000.parquet" in out.stderr and "Traceback" not in out.stderr


def test_show_renders_a_png(tmp_path, tiny_dataset):
    png = tmp_path / "sample.png"
    out = zstl("show", "--params", str(tiny_dataset["params"]), "--data", str(tiny_dataset["generated"] / "main"), "--index", "8", "--out", str(png))
    assert out.returncode == 0, out.stderr
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10_000
    out = zstl("show", "--params", str(tiny_dataset["params"]), "--data", str(tiny_dataset["generated"] / "main"), "--index", "99", "--out", str(png))
    assert out.returncode == 2 and "out of range" in out.stderr
