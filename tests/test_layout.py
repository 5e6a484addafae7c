"""The run-folder layout: one name per file, and the commands write what it names."""

from __future__ import annotations

from pathlib import Path

from vger_jax import layout


def test_folder_paths_compose():
    run = layout.RunFolder("runs/x")
    assert run.udf.metrics == Path("runs/x/udf/metrics.json")
    assert run.udf.checkpoint.meta == Path("runs/x/udf/checkpoint/meta.json")
    assert run.video.frame(7) == Path("runs/x/video/frames/007.png")
    assert run.cloud.cloud == Path("runs/x/cloud/cloud.ply")
    assert run.single_view.cloud == Path("runs/x/single_view/cloud.ply")
    assert run.rollout.trajectories == Path("runs/x/rollout/trajectories.npz")
    assert run.arm.metrics == Path("runs/x/arm/arm_metrics.json")
    assert run.previous_stage("udf", "ab" * 20) == Path("runs/x/previous/udf-" + "ab" * 8)
    assert run.lock == Path("runs/x") / layout.LOCK_FILE
    assert layout.SweepFolder("s").group(3) == Path("s/groups/group_003.json")
    assert layout.FitFolder("a") == layout.FitFolder(Path("a"))


def test_stage_folder_names_are_the_pipeline_stages():
    assert [d for d in layout.STAGE_DIRS] == [
        "input",
        "video",
        "reconstruction",
        "cloud",
        "single_view",
        "udf",
        "rollout",
        "arm",
    ]
    try:
        layout.RunFolder("r").stage("report")
    except ValueError as err:
        assert "report" in str(err)
    else:
        raise AssertionError("report has no stage folder")


def test_file_names_of_one_folder_are_distinct():
    for folder in (layout.FitFolder, layout.RolloutFolder, layout.ArmFolder, layout.SweepFolder):
        assert len(set(folder.FILES)) == len(folder.FILES), folder
        assert layout.LOCK_FILE not in folder.FILES
