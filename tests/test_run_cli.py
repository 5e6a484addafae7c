"""`vger run` / `vger demo` are generated from RunSettings: every field is a flag, presets set
the defaults, the earlier flag names still work. Parsing only: nothing runs here."""

from __future__ import annotations

import dataclasses
import warnings

import pytest
import tyro

from vger_jax.pipeline import PipelineError, RunSettings
from vger_jax.pipeline.command import RENAMED_FLAGS, DemoCommand, RunCommand, parse
from vger_jax.pipeline.settings import leaf_fields


def _flag(field: str) -> str:
    return "--" + field.replace("_", "-")


def _parse(*argv: str, demo: bool = False):
    notes: list[str] = []
    return parse(list(argv), demo=demo, warn=notes.append), notes


def test_every_run_settings_field_is_a_flag_of_run_and_demo():
    fields = leaf_fields(RunSettings)
    assert {
        "udf.steps",
        "udf.omega0",
        "policy.k",
        "rollout.integrator",
        "arm.policy.gain",
        "arm.control.avoidance",
        "video",
        "weights",
    } <= set(fields)
    for command in (RunCommand, DemoCommand):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", DeprecationWarning)  # get_parser: the argparse parser tyro builds
            parser = tyro.extras.get_parser(command, default=command(settings=RunSettings.template(scene="table")))
        flags = {flag for action in parser._actions for flag in action.option_strings}
        missing = [f for f in fields if _flag(f) not in flags]
        assert not missing, f"{command.__name__}: fields without a flag: {missing}"


def test_nested_flags_reach_the_nested_configs():
    command, _ = _parse(
        "--scene",
        "table",
        "--udf.omega0",
        "30",
        "--policy.k",
        "5",
        "--rollout.integrator",
        "euler",
        "--arm.control.avoidance",
        "ee",
        "--arm",
        "--weights",
        "dust3r=/m/d.pth",
        "--preset",
        "paper",
    )
    s = command.settings
    assert isinstance(s, RunSettings) and s.run_arm and s.udf.omega0 == 30.0 and s.policy.k == 5.0
    assert (
        s.rollout.integrator == "euler" and s.arm.control.avoidance == "ee" and s.weights == (("dust3r", "/m/d.pth"),)
    )
    assert (
        dataclasses.replace(s.udf, omega0=25.0) == RunSettings.paper(scene="table").udf
    )  # the paper preset's defaults


def test_earlier_flag_names_still_work_with_a_note():
    command, notes = _parse(
        "--scene",
        "stone",
        "--steps",
        "100",
        "--n-starts",
        "2",
        "--rollout-steps=90",
        "--dt",
        "0.02",
        "--n-points",
        "500",
        "--arm-steps",
        "7",
        "--uncertainty-radius",
        "0.1",
        "--far-fraction",
        "0.5",
    )
    s = command.settings
    assert (s.udf.steps, s.udf.n_points, s.udf.far_fraction) == (100, 500, 0.5)
    assert (s.rollout.n_starts, s.rollout.steps, s.rollout.dt, s.rollout.uncertainty_radius) == (2, 90, 0.02, 0.1)
    assert s.arm.steps == 7
    assert (
        len(notes) == 8
        and all("still works" in n for n in notes)
        and set(RENAMED_FLAGS) == {n.split()[0] for n in notes}
    )


def test_smoke_and_demo_defaults():
    command, _ = _parse("--smoke", "--seed", "3", demo=True)
    s = command.settings
    assert s.scene == "cabinet" and s.run_arm and s.image_size == 64 and s.udf.steps == 150 and s.udf.seed == 3
    assert s.rollout.compare_policies and s.rollout.guidance == "geodesic"  # the demo sets both policies side by side
    paper, _ = _parse("--rollout.guidance", "none", "--rollout.guidance-config.resolution", "32", demo=True)
    assert paper.settings.rollout.guidance == "none" and paper.settings.rollout.guidance_config.resolution == 32
    run, _ = _parse("img.png", "--scene", "table", "--out", "somewhere")
    assert str(run.image) == "img.png" and str(run.out) == "somewhere" and run.settings.n_frames == 21


def test_bad_settings_fail_with_the_settings_message():
    with pytest.raises(PipelineError, match="pass --scene"):
        _parse("--n-frames", "4")
    with pytest.raises(SystemExit):
        _parse("--scene", "kitchen")  # not one of the Literal's values: tyro names the valid ones


def test_presets_include_the_trusted_field_recipes_and_the_gpu_default_is_phantom_free(monkeypatch):
    from vger_jax.pipeline import command as run_command
    from vger_jax.udf import UDFConfig

    for name in ("quick_siren", "paper_grid"):
        command, _ = _parse("--scene", "table", "--preset", name)
        assert command.settings.udf == UDFConfig.preset(name) and command.settings.udf_preset == name
    monkeypatch.setattr(run_command, "default_preset", lambda: "paper_grid")
    command, _ = _parse(demo=True)
    assert command.settings.udf == UDFConfig.paper_grid()
    command, _ = _parse("--preset", "paper", demo=True)
    assert command.settings.udf == UDFConfig.paper()
