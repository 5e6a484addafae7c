"""Sharding the batch axis over a device mesh (vger_jax.parallel): sharded == single device for
batch_map, task-space and arm rollouts; a batch the device count does not divide; gradients;
a mesh of one; outputs that really span the devices; two processes (multi-host) on one machine.

XLA_FLAGS must be set before jax starts, so the 4-device checks run in a fresh process
(tests/_parallel_checks.py) with --xla_force_host_platform_device_count=4 added to the flags
the project already sets; the multi-process check starts 2 processes x 2 devices
(tests/_parallel_multiprocess.py) that meet through jax.distributed.initialize.
"""

import json
import os
import re
import socket
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from vger_jax.parallel import (
    BATCH_AXIS,
    batch_map,
    batch_spec,
    make_mesh,
    pad_batch,
    replicate,
    shard_batch,
    shard_count,
    to_host,
)
from vger_jax.policy import PolicyConfig, make_policy, rollout, sphere

ROOT = Path(__file__).resolve().parent.parent
# float32: a device integrates its slice with a smaller batch, so XLA may vectorise (and round)
# differently from the one-device program; observed differences are a few ulps (<= 3e-7).
SHARD_ATOL = 2e-6
# float32 gradients through 60 steps; a replicated argument's gradient is a sum over devices,
# added in another order than the one-device sum (observed 5e-7 on a gradient of size ~6).
GRAD_ATOL = 1e-5
SUBPROCESS_TIMEOUT_S = 300


def _env(device_count: int) -> dict:
    """This process's environment, with ``device_count`` CPU host devices forced. Keeps every
    other XLA flag (vger_jax._env adds its CPU flag on import; the child sees it and keeps it)."""
    env = dict(os.environ)
    flags = re.sub(r"--xla_force_host_platform_device_count=\S+", "", env.get("XLA_FLAGS", ""))
    env["XLA_FLAGS"] = f"{flags} --xla_force_host_platform_device_count={device_count}".strip()
    env["JAX_PLATFORMS"] = "cpu"
    env["PYTHONPATH"] = os.pathsep.join(p for p in (str(ROOT), env.get("PYTHONPATH", "")) if p)
    return env


def _last_json_line(stdout: str) -> dict:
    lines = [line for line in stdout.splitlines() if line.startswith("{")]
    assert lines, f"no JSON line in the child's output:\n{stdout}"
    return json.loads(lines[-1])


@pytest.fixture(scope="module")
def four_devices() -> dict:
    proc = subprocess.run(
        [sys.executable, str(ROOT / "tests" / "_parallel_checks.py")],
        env=_env(4),
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=SUBPROCESS_TIMEOUT_S,
    )
    assert proc.returncode == 0, f"4-device checks failed:\n{proc.stdout}\n{proc.stderr[-4000:]}"
    result = _last_json_line(proc.stdout)
    assert result["n_devices"] == 4, result
    return result


def test_sharded_rollout_equals_single_device(four_devices):
    r = four_devices
    for b in (8, 7):
        assert r[f"rollout_{b}_diff"] <= SHARD_ATOL, r
        assert r[f"rollout_{b}_reached_equal"], r
        assert r[f"rollout_{b}_shape"] == [b, 61, 3]
    assert r["rollout_presharded_diff"] <= SHARD_ATOL
    assert r["rollout_mesh_of_one_diff"] == 0.0  # a mesh of one runs the same arithmetic
    assert r["rollout_mesh_of_one_devices"] == 1
    assert r["rollout_retraces"] == 0  # new starts and goal under the mesh: no recompilation


def test_batch_map_equals_direct_call_and_handles_a_batch_of_7_on_4_devices(four_devices):
    r = four_devices
    for b in (8, 7):
        assert r[f"batch_map_{b}_diff"] <= SHARD_ATOL, r
        assert r[f"batch_map_{b}_shape"] == [b, 3]


def test_outputs_span_all_four_devices(four_devices):
    r = four_devices
    assert r["batch_map_8_devices"] == 4 and r["batch_map_8_spec"] == f"P('{BATCH_AXIS}',)"
    assert r["rollout_8_devices"] == 4 and r["arm_devices"] == 4 and r["shard_batch_devices"] == 4


def test_gradients_through_a_sharded_rollout_equal_unsharded(four_devices):
    r = four_devices
    assert r["grad_scale"] > 0.1  # the gradients are not trivially zero
    assert r["grad_start_diff"] <= GRAD_ATOL and r["grad_goal_diff"] <= GRAD_ATOL, r


def test_sharded_arm_rollout_equals_single_device(four_devices):
    r = four_devices
    assert r["arm_moved"] > 0.1  # the arm moved: the comparison has teeth
    assert r["arm_diff"] <= SHARD_ATOL and r["arm_reached_equal"], r
    assert r["arm_shape"] == [8, 41, 3]


def test_shard_batch_refuses_a_batch_that_does_not_divide(four_devices):
    assert "pad_batch" in four_devices["shard_batch_7_error"] and "7" in four_devices["shard_batch_7_error"]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("localhost", 0))
        return s.getsockname()[1]


def test_two_processes_through_jax_distributed():
    address = f"localhost:{_free_port()}"
    script = str(ROOT / "tests" / "_parallel_multiprocess.py")
    procs = [
        subprocess.Popen(
            [sys.executable, script, address, "2", str(i)],
            env=_env(2),
            cwd=ROOT,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        for i in range(2)
    ]
    outputs = []
    try:
        for p in procs:
            stdout, stderr = p.communicate(timeout=SUBPROCESS_TIMEOUT_S)
            assert p.returncode == 0, f"process failed:\n{stdout}\n{stderr[-4000:]}"
            outputs.append(_last_json_line(stdout))
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait()
    assert sorted(o["process_id"] for o in outputs) == [0, 1]
    for o in outputs:
        assert o["process_count"] == 2 and o["global_devices"] == 4 and o["local_devices"] == 2
        assert o["multi_process_mesh"] and o["shape"] == [7, 31, 3]
        assert o["diff"] <= SHARD_ATOL, o


# In this process (however many devices it has): a mesh of one, padding, validation.


def _row_fn(w, x, *, scale):
    return {"y": jnp.tanh(x @ w) * scale, "norm": jnp.linalg.norm(x, axis=-1)}


def test_mesh_of_one_is_the_same_program_as_a_direct_call():
    one = make_mesh(jax.devices()[:1])
    assert shard_count(one) == 1 and one.axis_names == (BATCH_AXIS,)
    w = jnp.asarray([[0.5, -0.2, 0.1], [0.0, 0.3, 0.2], [0.1, 0.1, -0.4]], jnp.float32)
    x = jnp.asarray(np.random.default_rng(0).normal(size=(5, 3)), jnp.float32)
    got = batch_map(_row_fn, w, x, mesh=one, in_axes=(None, 0), static={"scale": 3.0})
    want = jax.jit(_row_fn, static_argnames="scale")(w, x, scale=3.0)
    np.testing.assert_array_equal(got["y"], want["y"])
    np.testing.assert_array_equal(got["norm"], want["norm"])

    policy = make_policy(sphere([0.0, 0.0, 0.0], 0.3), (1.0, 0.0, 0.0), config=PolicyConfig(gain=2.0, max_speed=1.0))
    starts = np.array([[-1.0, 0.2, 0.1], [-1.0, -0.3, 0.2], [-0.8, 0.1, -0.4]], np.float32)
    a = rollout(policy, starts, steps=40, dt=0.02, mesh=one)
    b = rollout(policy, starts, steps=40, dt=0.02)
    for x_a, x_b in zip(jax.tree.leaves(a), jax.tree.leaves(b)):
        np.testing.assert_array_equal(x_a, x_b)


def test_make_mesh_defaults_and_errors():
    mesh = make_mesh()
    assert list(mesh.devices.flat) == jax.devices() and shard_count(mesh) == jax.device_count()
    assert batch_spec(mesh) == jax.sharding.PartitionSpec(BATCH_AXIS)
    with pytest.raises(ValueError, match="at least one device"):
        make_mesh([])
    with pytest.raises(ValueError, match="more than once"):
        make_mesh([jax.devices()[0]] * 2)
    with pytest.raises(ValueError, match="not an axis of the mesh"):
        batch_spec(mesh, "config")


def test_pad_batch_repeats_the_last_row():
    x = np.arange(15.0).reshape(5, 3)
    tree = {"x": x, "i": jnp.arange(5)}
    padded, n = pad_batch(tree, 4)
    assert n == 5 and isinstance(padded["x"], np.ndarray)  # host data stays on the host
    np.testing.assert_array_equal(padded["x"], np.concatenate([x, x[-1:].repeat(3, 0)]))
    np.testing.assert_array_equal(padded["i"], [0, 1, 2, 3, 4, 4, 4, 4])
    same, n = pad_batch(tree, 5)
    assert same is tree and n == 5
    jitted = jax.jit(lambda t: pad_batch(t, 3)[0])(jnp.asarray(x))
    np.testing.assert_array_equal(jitted, np.concatenate([x, x[-1:]]))
    with pytest.raises(ValueError, match="positive int"):
        pad_batch(x, 0)
    with pytest.raises(ValueError, match="different leading sizes"):
        pad_batch({"a": x, "b": x[:2]}, 2)
    with pytest.raises(ValueError, match="scalar leaf"):
        pad_batch({"a": x, "b": 1.0}, 2)
    with pytest.raises(ValueError, match="empty batch"):
        pad_batch(np.zeros((0, 3)), 2)


def test_batch_map_validates_its_arguments():
    w, x = jnp.eye(3), jnp.ones((4, 3))
    with pytest.raises(ValueError, match="2 entries for 1"):
        batch_map(_row_fn, x, in_axes=(0, None), static={"scale": 1.0})
    with pytest.raises(ValueError, match=r"in_axes\[1\] must be 0"):
        batch_map(_row_fn, w, x, in_axes=(None, 1), static={"scale": 1.0})
    with pytest.raises(ValueError, match="at least one batched"):
        batch_map(_row_fn, w, x, in_axes=None, static={"scale": 1.0})
    with pytest.raises(ValueError, match="batch size 3"):
        batch_map(lambda a, b: a + b, x, x[:3])
    with pytest.raises(ValueError, match="batch axis first"):
        batch_map(lambda a: a.sum(), x)
    with pytest.raises(TypeError, match="hashable"):
        batch_map(_row_fn, w, x, in_axes=(None, 0), static={"scale": [1.0]})
    with pytest.raises(TypeError, match="jax.sharding.Mesh"):
        batch_map(_row_fn, w, x, in_axes=(None, 0), mesh="gpu", static={"scale": 1.0})
    policy = make_policy(sphere([0.0, 0.0, 0.0], 0.3), (1.0, 0.0, 0.0))
    with pytest.raises(ValueError, match=r"needs a batch of starts \(B, 3\)"):
        rollout(policy, [-1.0, 0.0, 0.0], steps=5, mesh=make_mesh())


def test_placement_helpers_on_this_process():
    mesh = make_mesh(jax.devices()[:1])
    placed = shard_batch({"x": np.ones((4, 3), np.float32)}, mesh)
    assert isinstance(placed["x"], jax.Array) and placed["x"].sharding.spec == batch_spec(mesh)
    rep = replicate(np.arange(3.0), mesh)
    assert rep.sharding.spec == jax.sharding.PartitionSpec()
    host = to_host({"x": placed["x"], "r": rep})
    assert isinstance(host["x"], np.ndarray) and host["x"].shape == (4, 3)
    np.testing.assert_array_equal(host["r"], [0.0, 1.0, 2.0])
