import sys
from pathlib import Path

import torch
import torch.distributed as dist
import torch.multiprocessing as mp
from mlflow.tracking import MlflowClient

from train_fixtures import run_cli, stage_args, tiny_train_params, trained, write_params  # noqa: F401
from zstl.models import checkpoint
from zstl.training import distributed
from zstl.training.losses import info_nce

WORLD = 2


def _inputs() -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(0)
    return torch.randn(8, 5, generator=g), torch.randn(8, 5, generator=g), torch.tensor([0, 1, 1, 2, 3, 4, 0, 5])


def _gather_worker(rank: int, init_file: str, out_dir: str) -> None:
    dist.init_process_group("gloo", init_method=f"file://{init_file}", rank=rank, world_size=WORLD)
    a, b, groups = (x.chunk(WORLD)[rank].clone() for x in _inputs())
    a.requires_grad_(True)
    loss = info_nce(distributed.gather_with_grad(a), distributed.gather_with_grad(b), 10.0, distributed.gather(groups))
    loss.backward()
    total = distributed.all_reduce_sum(torch.tensor([float(rank)]))
    objects = distributed.gather_objects({"rank": rank})
    torch.save({"loss": loss.detach(), "grad": a.grad, "total": total, "objects": objects}, Path(out_dir) / f"{rank}.pt")
    dist.destroy_process_group()


def test_gathered_contrastive_loss_has_the_global_batch_gradient(tmp_path):
    # spawn, not fork: a fork of a process whose OpenMP pool has run can deadlock
    mp.spawn(_gather_worker, args=(str(tmp_path / "init"), str(tmp_path)), nprocs=WORLD)
    a, b, groups = _inputs()
    a.requires_grad_(True)
    loss = info_nce(a, b, 10.0, groups)
    loss.backward()
    for rank in range(WORLD):
        result = torch.load(tmp_path / f"{rank}.pt", weights_only=True)
        assert torch.allclose(result["loss"], loss.detach())
        # each rank's loss is the global one and the gather's backward sums all ranks'
        # gradients; DDP's averaging over WORLD ranks then gives exactly the global gradient
        assert torch.allclose(result["grad"], WORLD * a.grad.chunk(WORLD)[rank], atol=1e-6)
        assert result["total"].item() == 1.0 and result["objects"] == [{"rank": 0}, {"rank": 1}]


def test_single_process_helpers_are_identities():
    x = torch.arange(4.0)
    assert distributed.gather_with_grad(x) is x and distributed.gather(x) is x
    assert torch.equal(distributed.all_reduce_sum(x), x) and distributed.gather_objects(3) == [3]


def test_torchrun_trains_with_two_cpu_processes(trained, tmp_path):
    raw = tiny_train_params(trajectory={"epochs": 2, "batch_size": 4})
    params = write_params(tmp_path / "params.yaml", raw)
    out, log_csv = tmp_path / "trajectory", tmp_path / "trajectory.csv"
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    args = stage_args("train-trajectory", params, trained["split"], out, log_csv, trained["embedding"])
    launcher = [sys.executable, "-m", "torch.distributed.run", "--standalone", f"--nproc_per_node={WORLD}"]
    result = run_cli(args, {"MLFLOW_TRACKING_URI": uri}, launcher=launcher)
    assert result.returncode == 0, result.stderr[-3000:]
    assert result.stderr.count("train-trajectory epoch 2/2") == 1  # only rank 0 reports
    state = checkpoint.load(out / checkpoint.LAST)
    assert state["epoch"] == 2 and len(state["rng"]) == WORLD
    assert not torch.equal(state["rng"][0]["torch"], state["rng"][1]["torch"])  # per-rank dropout streams
    assert len(log_csv.read_text().splitlines()) == 3
    client = MlflowClient(tracking_uri=uri)
    experiment = client.get_experiment_by_name("zstl").experiment_id
    (run,) = client.search_runs([experiment], filter_string="tags.stage = 'train-trajectory'")
    assert run.info.status == "FINISHED" and len(client.get_metric_history(run.info.run_id, "trajectory/val_total")) == 2
    assert len(client.search_runs([experiment])) == 2  # with rank 0's pipeline run: the other rank tracks nothing
