"""The commands: the only code that takes paths, writes run folders and draws figures.

Each command is read -> compute -> render -> write, under the run-folder lock
(``vger_jax.storage.run_folder_lock``). compute is a function of a stage package that returns a
value; render turns the value into ``matplotlib`` Figures (``vger_jax.viz``); write puts the
value and the figures (PNG via ``vger_jax.viz.figures.figure_png``) into the folder that
``vger_jax.layout`` describes, each file atomically, the metrics file last. The pipeline's
stages call the same pieces with values they already hold.

``vger fit`` (``commands.fit``)::

    fit_udf(cloud, config, checkpoint_dir=...) -> FitResult                  # vger_jax.udf
    fit_metrics(result, config, *, cloud, preset, synthetic, wall_s) -> dict
    render_fit_figure(result, title) -> Figure
    write_fit_folder(out, result, figure, metrics) -> Path
    fit_command(cloud, out, *, preset, steps, seed, progress, **overrides) -> dict

``vger rollout`` (``commands.rollout``)::

    load_rollout_field(udf_dir, *, uncertainty_radius, uncertainty_dir) -> (field, points | None)
    choose_starts(field, points, goal, *, start | random_starts, seed, ...) -> (starts (B, 3), source)
    policy_grid(field, lower, upper, *, config, guidance_config) -> GuidanceGrid  # one per field
    compute_rollouts(field, goal, starts, *, config, steps, dt, integrator, goal_tolerance,
                     robot_radius, guidance, guidance_config, grid, box, cloud)
                     -> RolloutOutcome                                        # vger_jax.policy.evaluation
    rollout_metrics(outcome, *, udf_dir, start_source, uncertainty_radius, load_s) -> dict
    render_rollout_figures(outcome, *, points, title) -> {file name: Figure}
    write_rollout_folder(out, outcome, figures, metrics) -> Path
    rollout_command(udf_dir, goal, *, out, start | random_starts, ...) -> dict

``vger arm`` (``commands.arm``)::

    arm_starts(arm, q0, batch, spread, seed) -> (B, n)                        # vger_jax.arm.drive
    compute_arm_rollouts(arm, field, goal, starts, *, points, avoidance, compare, steps, dt,
                         dynamics, goal_tolerance, policy_config, arm_config, guidance,
                         guidance_config, box) -> ArmOutcome
    arm_metrics(outcome, *, udf_dir, model, base_position, base_yaw) -> dict
    render_arm_figure(outcome, *, title) -> Figure
    write_arm_folder(out, outcome, figure, metrics) -> Path
    arm_command(udf_dir, goal, *, out, ...) -> dict

``vger sweep`` (``commands.sweep``)::

    plan_udf_sweep(grid, seeds, ...) / plan_policy_sweep(grid, seeds, ...) -> SweepPlan
    SweepStore(out, plan.spec).open(); plan.run(store) -> SweepResult         # vger_jax.sweep.runner
    render_sweep_figure(result, title, synthetic) -> Figure
    sweep_report(result, *, synthetic, resumed_groups, wall_s) -> dict
    write_sweep_folder(out, result, figure, report) -> Path
    sweep_command(kind, grid, seeds, out, ...) -> dict

``vger view`` (``commands.view``): ``view_command(run_dir, *, host, port, open_browser,
resolution)``, reads only.

``vger export`` (``commands.export``): ``export_mesh_command(fit_dir, out, *, level, resolution)``,
``export_transforms_command(video_dir, out)``, ``export_scene_command(run_dir, out, *, html,
mesh_resolution)`` (``vger_jax.exports`` under the folder's lock).

The submodules are imported on use (``vger_jax.commands.fit`` ...): the arm's pulls in MuJoCo
and the view's viser, and ``import vger_jax`` stays light.
"""

__all__ = ["arm", "export", "fit", "rollout", "sweep", "view"]
