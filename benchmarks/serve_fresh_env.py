"""Whether the logged planner is self-contained: it plans in a fresh virtual environment that
holds only the model's requirements, with no zstl installed.

    python benchmarks/serve_fresh_env.py [--model models/trajectory] [--python python3] [--venv DIR]

Saves the checkpoint directory ``--model`` as a pyfunc model (``serving.save_planner``) in a
temporary directory; creates a virtual environment with ``--python -m venv`` (in a temporary
directory, or ``--venv DIR``, kept and reused) and installs the model's ``requirements.txt``
into it with pip, and nothing else; checks that zstl cannot be imported there; then, in that
environment and from a working directory outside the model, runs
``mlflow.pyfunc.load_model(<model dir>).predict(df)`` for the README's request
(``serving.EXAMPLE_SCENE``, ``serving.EXAMPLE_INSTRUCTION``). Prints each step and its time,
the requirements, where zstl was imported from, the third-party modules planning imported,
the plan's summary, and how far its ``mu`` is from the plan the same model makes here, in
the project's environment. Takes minutes: pip downloads the requirements.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import mlflow
import numpy as np

from zstl.inference import serving

# Run by the fresh environment's python: argv[1] the model directory, argv[2] the request (JSON).
PLAN = """
import json, sys
import mlflow.pyfunc
import pandas as pd

request = json.loads(open(sys.argv[2]).read())
plan = mlflow.pyfunc.load_model(sys.argv[1]).predict(pd.DataFrame(request))[0]
import zstl.inference.serving
top = sorted({name.split(".")[0] for name in sys.modules} - set(sys.stdlib_module_names))
print(json.dumps({"zstl": zstl.inference.serving.__file__, "modules": [m for m in top if not m.startswith("_")], "plan": plan}))
"""
NOT_FOR_PLANNING = ("dvc", "matplotlib", "vl_convert")
SHOWN = ("instruction", "plan_steps", "stop_step", "final_pose", "stopped", "collision_free", "filtered", "min_clearance_m")


def _step(what: str, started: float) -> None:
    print(f"{what} ({time.monotonic() - started:.1f} s)", flush=True)


def _run(command: list[str], **kwargs: object) -> subprocess.CompletedProcess:
    done = subprocess.run(command, capture_output=True, text=True, **kwargs)
    if done.returncode != 0:
        sys.exit(f"{' '.join(command[:4])} ... exited with {done.returncode}:\n{(done.stdout + done.stderr)[-4000:]}")
    return done


def make_venv(python: str, venv: Path, requirements: Path) -> Path:
    """``venv`` created (unless it exists) with only ``requirements`` installed; its python."""
    started = time.monotonic()
    if not (venv / "bin" / "python").is_file():
        _run([python, "-m", "venv", str(venv)])
        _step(f"created the virtual environment {venv} with {python}", started)
    _run([str(venv / "bin" / "python"), "-m", "pip", "install", "-q", "-r", str(requirements)])
    installed = _run([str(venv / "bin" / "python"), "-m", "pip", "list", "--format=freeze"]).stdout.split()
    _step(f"pip installed the requirements: {len(installed)} distributions in the environment", started)
    names = {line.split("==")[0].lower() for line in installed}
    print(f"  zstl installed: {'zstl' in names}; dvc: {'dvc' in names}; matplotlib: {'matplotlib' in names}; "
          f"vl-convert-python: {'vl-convert-python' in names}")  # fmt: skip
    return venv / "bin" / "python"


def plan_there(python: Path, model: Path, request: Path, workdir: Path) -> dict:
    """The fresh environment's answer: where zstl came from, what was imported, the plan."""
    found = _run([str(python), "-c", "import importlib.util; print(importlib.util.find_spec('zstl'))"], cwd=workdir)
    print(f"  zstl importable before the model is loaded: {'no' if found.stdout.strip() == 'None' else found.stdout.strip()}")
    started = time.monotonic()
    answer = json.loads(_run([str(python), "-c", PLAN, str(model), str(request)], cwd=workdir).stdout.splitlines()[-1])
    _step("loaded the model and planned in the fresh environment", started)
    return answer


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--model", default="models/trajectory", help="a trajectory checkpoint directory")
    parser.add_argument("--python", default="python3", help="the interpreter that creates the environment")
    parser.add_argument("--venv", type=Path, help="the environment's directory, kept and reused (default: a temporary one)")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        started = time.monotonic()
        model = work / "planner"
        serving.save_planner(Path(args.model), model)
        _step(f"saved {args.model} as the model directory {model}", started)
        requirements = model / "requirements.txt"
        print("  requirements.txt: " + " ".join(requirements.read_text().split()))
        print(f"  code: {' '.join(sorted(p.name for p in (model / 'code').iterdir()))}")
        request = work / "request.json"
        request.write_text(json.dumps(serving.example_input().to_dict("list")))
        python = make_venv(args.python, args.venv or work / "venv", requirements)
        (work / "cwd").mkdir()
        answer = plan_there(python, model, request, work / "cwd")
        here = mlflow.pyfunc.load_model(str(model)).predict(serving.example_input())[0]
    print(f"  zstl imported from: {answer['zstl']}")
    print(f"  third-party modules imported: {' '.join(answer['modules'])}")
    print(f"  not for planning, imported: {' '.join(m for m in NOT_FOR_PLANNING if m in answer['modules']) or 'none'}")
    plan = answer["plan"]
    print("  plan: " + json.dumps({key: plan[key] for key in SHOWN}))
    gap = float(np.max(np.abs(np.asarray(plan["mu"]) - np.asarray(here["mu"]))))
    print(f"  largest |mu| difference from the plan made in this environment: {gap:.3g}")


if __name__ == "__main__":
    main()
