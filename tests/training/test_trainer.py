import csv
import os
import signal
import subprocess
import sys
import textwrap

import pytest
import torch

from pipspose.errors import DataFormatError
from pipspose.testing.toy_stage import ToyStage
from pipspose.training.checkpoint import load_checkpoint
from pipspose.training.trainer import (
    TrainerConfig,
    TrainingDivergedError,
    list_snapshots,
    train,
)


def _cfg(**kw):
    base = dict(
        max_steps=20, lr=0.05, log_every=2, ckpt_every=5, seed=3, progress=False, tensorboard=False
    )
    base.update(kw)
    return TrainerConfig(**base)


def _weights(model):
    return torch.cat([p.detach().flatten() for p in model.parameters()])


def test_training_reduces_loss_and_logs(tmp_path):
    res = train(ToyStage(), _cfg(max_steps=60, lr=0.2, tensorboard=True), tmp_path)
    rows = list(csv.DictReader((tmp_path / "toy" / "log.csv").open()))
    mse = [float(r["value"]) for r in rows if r["name"] == "mse"]
    assert len(mse) == 30 and mse[-1] < 0.1 * mse[0]
    assert any((tmp_path / "toy" / "tb").iterdir())  # TensorBoard event file
    ck = load_checkpoint(tmp_path / "toy" / "checkpoint.pt")
    assert ck.step == 60 and ck.config["stage"]["width"] == 4
    assert res.resumed_from == 0


def test_resume_gives_the_same_result(tmp_path):
    full = train(ToyStage(), _cfg(), tmp_path / "a")
    train(ToyStage(), _cfg(max_steps=10), tmp_path / "b")
    resumed = train(ToyStage(), _cfg(), tmp_path / "b")
    assert resumed.resumed_from == 10
    assert torch.equal(_weights(full.model), _weights(resumed.model))
    steps = [
        int(r["step"])
        for r in csv.DictReader((tmp_path / "b" / "toy" / "log.csv").open())
        if r["name"] == "loss"
    ]
    assert steps == sorted(set(steps))  # no duplicated rows after resume


def test_resumed_log_continues_the_stages_cpu_time(tmp_path):
    train(ToyStage(), _cfg(max_steps=10), tmp_path)
    before = float(load_checkpoint(tmp_path / "toy" / "checkpoint.pt").extra["cpu_s"])
    train(ToyStage(), _cfg(), tmp_path)
    rows = [r for r in csv.DictReader((tmp_path / "toy" / "log.csv").open())]
    cpu = [(int(r["step"]), float(r["value"])) for r in rows if r["name"] == "cpu_s"]
    assert [s for s, _ in cpu] == sorted(s for s, _ in cpu)
    values = [v for _, v in cpu]
    assert values == sorted(values)  # no restart at the resume (step 10 -> 12)
    assert min(v for s, v in cpu if s > 10) >= before > 0


def test_snapshots_hold_the_weights_of_their_step(tmp_path):
    """Snapshots every 5 steps (and at the end) equal a run stopped at that step; a
    resumed run adds the later ones; each carries its CPU time so far."""
    train(ToyStage(), _cfg(max_steps=12, snapshot_every=5), tmp_path / "a")
    snaps = list_snapshots(tmp_path / "a" / "toy")
    assert [s for s, _ in snaps] == [5, 10, 12]
    short = train(ToyStage(), _cfg(max_steps=10), tmp_path / "b")
    ck = load_checkpoint(snaps[1][1])
    assert ck.step == 10 and ck.optimizer is None and ck.rng is None
    got = torch.cat([v.flatten() for v in ck.model.values()])
    assert torch.equal(got, _weights(short.model))
    cpu = [float(load_checkpoint(p).extra["cpu_s"]) for _, p in snaps]
    assert cpu == sorted(cpu) and cpu[0] > 0
    train(ToyStage(), _cfg(max_steps=20, snapshot_every=5), tmp_path / "a")  # resume
    assert [s for s, _ in list_snapshots(tmp_path / "a" / "toy")] == [5, 10, 12, 15, 20]
    with pytest.raises(Exception, match="snapshot_every"):
        TrainerConfig(snapshot_every=-1)


def test_kill_9_halfway_then_rerun_is_identical(tmp_path):
    script = textwrap.dedent(
        f"""
        import os, signal, sys
        from pipspose.testing.toy_stage import ToyStage
        from pipspose.training.trainer import TrainerConfig, train
        kill = len(sys.argv) > 1
        def on_step(step, _):
            if kill and step == 14:
                os.kill(os.getpid(), signal.SIGKILL)
        cfg = TrainerConfig(max_steps=20, lr=0.05, log_every=2, ckpt_every=5, seed=3, progress=False, tensorboard=False)
        train(ToyStage(), cfg, {str(tmp_path / "run")!r}, on_step=on_step)
        """
    )
    p = subprocess.run([sys.executable, "-c", script, "kill"], capture_output=True)
    assert p.returncode == -signal.SIGKILL
    assert load_checkpoint(tmp_path / "run" / "toy" / "checkpoint.pt").step == 10
    p = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True)
    assert p.returncode == 0, p.stderr
    full = train(ToyStage(), _cfg(), tmp_path / "ref")
    ck = load_checkpoint(tmp_path / "run" / "toy" / "checkpoint.pt")
    model = ToyStage().build_model()
    model.load_state_dict(ck.model)
    assert ck.step == 20 and torch.equal(_weights(model), _weights(full.model))


def test_nan_guard_stops_and_keeps_last_good_checkpoint(tmp_path):
    with pytest.raises(
        TrainingDivergedError,
        match=r"loss=nan.* at step 8; the last good checkpoint .*step 5\) is kept",
    ):
        train(ToyStage(nan_at=7), _cfg(), tmp_path)
    ck = load_checkpoint(tmp_path / "toy" / "checkpoint.pt")
    assert ck.step == 5
    assert all(torch.isfinite(v).all() for v in ck.model.values())


def test_resume_with_another_config_is_refused(tmp_path):
    train(ToyStage(), _cfg(max_steps=5), tmp_path)
    with pytest.raises(
        DataFormatError, match="another config.*global_batch: checkpoint has 8, run has 16"
    ):
        train(ToyStage(global_batch=16), _cfg(), tmp_path)


_DDP_WORKER = textwrap.dedent(
    """
    import os, sys, torch
    from pipspose.testing.toy_stage import ToyStage
    from pipspose.training.distributed import init_distributed, wrap_model, shutdown
    rank, world, initfile, out = int(sys.argv[1]), int(sys.argv[2]), sys.argv[3], sys.argv[4]
    os.environ.update(RANK=str(rank), WORLD_SIZE=str(world), LOCAL_RANK=str(rank))
    info = init_distributed("cpu", init_method="file://" + initfile)
    stage = ToyStage(global_batch=8)
    torch.manual_seed(0)
    model = wrap_model(stage.build_model(), info)
    g = torch.Generator().manual_seed(11)
    batch = stage.batch(0, g, info.rank, info.world_size)
    stage.loss_dict(model, batch, g)["loss"].backward()
    if rank == 0:
        torch.save([p.grad for p in model.parameters()], out)
    shutdown(info)
    """
)


def test_ddp_two_processes_match_one_process_with_combined_batch(tmp_path):
    env = {k: v for k, v in os.environ.items() if k not in ("RANK", "WORLD_SIZE", "LOCAL_RANK")}
    procs = [
        subprocess.Popen(
            [
                sys.executable,
                "-c",
                _DDP_WORKER,
                str(r),
                "2",
                str(tmp_path / "init"),
                str(tmp_path / "g2.pt"),
            ],
            env=env,
            stderr=subprocess.PIPE,
            text=True,
        )
        for r in range(2)
    ]
    for p in procs:
        _, err = p.communicate(timeout=120)
        assert p.returncode == 0, err
    p = subprocess.run(
        [
            sys.executable,
            "-c",
            _DDP_WORKER,
            "0",
            "1",
            str(tmp_path / "init1"),
            str(tmp_path / "g1.pt"),
        ],
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert p.returncode == 0, p.stderr
    g2 = torch.load(tmp_path / "g2.pt", weights_only=True)
    g1 = torch.load(tmp_path / "g1.pt", weights_only=True)
    for a, b in zip(g1, g2):
        assert torch.allclose(a, b, atol=1e-6)
    assert any(a.abs().max() > 1e-3 for a in g1)
