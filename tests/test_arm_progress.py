"""Progress reports from inside the compiled arm rollout (``arm_rollout(progress_fn=...)``)."""

import os
import re
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from vger_jax.arm import ArmConfig, arm_rollout, load_arm, make_controller
from vger_jax.arm import rollout as rollout_module
from vger_jax.parallel import make_mesh
from vger_jax.policy import PolicyConfig, make_policy, sphere

# EVERY = STEPS // PROGRESS_REPORTS, the default interval, so the explicit and the default
# call share one compiled program: reports after steps 2, 4, ..., 40.
STEPS, DT, EVERY = 40, 0.02, 2
REPORTS = list(range(EVERY, STEPS + 1, EVERY))
Q0 = np.array([[1.2, 0.8, 0.6], [0.9, 0.5, 0.4], [0.3, 0.9, 0.9]])


@pytest.fixture(scope="module")
def setup():
    arm = load_arm("planar3")
    policy = make_policy(
        sphere([0.3, 0.45, 0.0], 0.08),
        jnp.asarray([0.5, -0.2, 0.0], jnp.float32),
        config=PolicyConfig(gain=2.0, max_speed=0.5),
    )
    return arm, make_controller(policy, ArmConfig())


def test_reports_from_inside_the_scan_once_per_report_for_a_batch(setup, monkeypatch):
    arm, controller = setup
    raw = []
    report = rollout_module._PROGRESS.report
    monkeypatch.setattr(rollout_module._PROGRESS, "report", lambda *a: (raw.append(a[1]), report(*a)))
    seen = []
    result = arm_rollout(
        arm, controller, Q0, steps=STEPS, dt=DT, progress_fn=lambda s, t: seen.append((s, t)), progress_every=EVERY
    )
    assert seen == [(step, STEPS) for step in REPORTS]
    assert raw == REPORTS  # one host call per report, not one per start (the step is not batched)
    assert len(rollout_module._PROGRESS) == 0  # released once the result is ready
    plain = arm_rollout(arm, controller, Q0, steps=STEPS, dt=DT)
    np.testing.assert_array_equal(np.asarray(result.joints), np.asarray(plain.joints))
    np.testing.assert_array_equal(np.asarray(result.reached_step), np.asarray(plain.reached_step))


def test_a_new_progress_fn_reuses_the_compiled_program(setup):
    arm, controller = setup
    first, second = [], []
    arm_rollout(arm, controller, Q0, steps=STEPS, dt=DT, progress_fn=lambda s, t: first.append(s), progress_every=EVERY)
    traces = rollout_module._TRACE_COUNT[0]
    arm_rollout(
        arm, controller, Q0 - 0.1, steps=STEPS, dt=DT, progress_fn=lambda s, t: second.append(s), progress_every=EVERY
    )
    assert rollout_module._TRACE_COUNT[0] == traces
    assert first == second == REPORTS


def test_no_callback_is_compiled_in_without_progress_fn(setup):
    arm, controller = setup
    args = (arm, controller, jnp.asarray(Q0, jnp.float32), jnp.float32(DT), jnp.float32(0.01), None, jnp.int32(0))
    static = {"steps": STEPS, "dynamics": False, "substeps": 0, "record_spheres": False}
    without = rollout_module._rollout_jit.lower(*args, **static, progress_every=0).as_text()
    with_reports = rollout_module._rollout_jit.lower(*args, **static, progress_every=EVERY).as_text()
    assert "callback" not in without.lower()
    assert "callback" in with_reports.lower()


def test_default_interval(setup):
    arm, controller = setup
    assert max(1, STEPS // rollout_module.PROGRESS_REPORTS) == EVERY
    seen = []
    arm_rollout(arm, controller, Q0, steps=STEPS, dt=DT, progress_fn=lambda s, t: seen.append(s))
    assert seen == REPORTS


@pytest.mark.slow
def test_reports_on_a_mesh_end_on_the_last_step(setup):
    """Through batch_map (a mesh of one here), with an interval that does not divide the
    steps: the reports count back from the last step (40 = 1 + 13 x 3)."""
    arm, controller = setup
    on_mesh = []
    arm_rollout(
        arm,
        controller,
        Q0,
        steps=STEPS,
        dt=DT,
        mesh=make_mesh(jax.devices()[:1]),
        progress_fn=lambda s, t: on_mesh.append(s),
        progress_every=3,
    )
    assert on_mesh == list(range(4, STEPS + 1, 3))


FOUR_DEVICES = """
import vger_jax, jax, jax.numpy as jnp, numpy as np
from vger_jax.arm import ArmConfig, arm_rollout, load_arm, make_controller
from vger_jax.parallel import make_mesh
from vger_jax.policy import PolicyConfig, make_policy, sphere
assert len(jax.devices()) == 4
arm = load_arm("planar3")
policy = make_policy(sphere([0.3, 0.45, 0.0], 0.08), jnp.asarray([0.5, -0.2, 0.0], jnp.float32), config=PolicyConfig())
seen = []
q0 = np.tile([[1.2, 0.8, 0.6], [0.9, 0.5, 0.4]], (4, 1))
arm_rollout(arm, make_controller(policy, ArmConfig()), q0, steps=10, dt=0.02, mesh=make_mesh(),
            progress_fn=lambda s, t: seen.append(s), progress_every=3)
print("REPORTS", seen)
"""


@pytest.mark.slow
def test_four_devices_report_once():
    """On a mesh of 4 (forced CPU devices, a fresh process) every device runs the callback;
    the host keeps the first shard's, so each report arrives once."""
    env = dict(os.environ)
    flags = re.sub(r"--xla_force_host_platform_device_count=\S+", "", env.get("XLA_FLAGS", ""))
    env.update(
        XLA_FLAGS=f"{flags} --xla_force_host_platform_device_count=4".strip(),
        JAX_PLATFORMS="cpu",
        PYTHONPATH=os.pathsep.join(
            p for p in (str(Path(__file__).resolve().parent.parent), env.get("PYTHONPATH", "")) if p
        ),
    )
    proc = subprocess.run([sys.executable, "-c", FOUR_DEVICES], env=env, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "REPORTS [4, 7, 10]" in proc.stdout


def test_registry_drops_late_and_repeated_reports():
    """Several devices report the same steps (one shard each, in any order); a function
    compiled into an outer program is called again by each execution."""
    registry = rollout_module._ProgressRegistry()
    seen = []
    token = registry.register(lambda s, t: seen.append((s, t)), first_step=4, total=10)
    for step in (4, 4, 8, 4, 8, 10, 8, 10):  # two devices, the second one late
        registry.report(token, step)
    assert seen == [(4, 10), (8, 10), (10, 10)]
    for step in (4, 4, 8, 8, 10, 10):  # the next execution of an outer jit, on two devices
        registry.report(token, step)
    assert [s for s, _ in seen] == [4, 8, 10, 4, 8, 10]
    registry.release(token)
    registry.report(token, 4)  # after release: ignored
    assert len(seen) == 6 and len(registry) == 0


def test_bad_progress_arguments(setup):
    arm, controller = setup
    with pytest.raises(TypeError, match="progress_fn must be callable"):
        arm_rollout(arm, controller, Q0, steps=STEPS, dt=DT, progress_fn=3)
    with pytest.raises(ValueError, match="progress_every must be an int >= 0"):
        arm_rollout(arm, controller, Q0, steps=STEPS, dt=DT, progress_fn=print, progress_every=-1)
