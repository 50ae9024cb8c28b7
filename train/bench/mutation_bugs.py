"""The one-line bugs ``make mutation``'s ``--bugs`` run introduces (:mod:`.mutation`): the
classes of bug a reviewer of a study checks, each with the tests that are to catch it.
Data only, apart from the runner, so the runner's module stays small."""

from __future__ import annotations

from dataclasses import dataclass

RESCUE_RULES = "tests/rescue/test_rescue_rules.py"


@dataclass(frozen=True)
class Bug:
    """A one-line bug of a class that matters: the text ``before`` (found exactly once in
    ``path``) becomes ``after``; ``tests`` must pass without it and fail with it."""

    what: str
    path: str
    before: str
    after: str
    tests: tuple[str, ...]


_STATS_T = "tests/platform/test_report_statistics.py::"
#: The classes of bug a reviewer of a study checks, each as a one-line change, with the
#: tests that are to catch it (``--bugs`` runs them: clean, then with the bug).
BUGS = (
    Bug("Holm's adjusted p values on the wrong tests", "train/reports/stats.py",
        "for t, r, pa in zip(tests, rej, p_adj):",
        "for t, r, pa in zip(tests, rej[::-1], p_adj[::-1]):",
        (_STATS_T + "test_holm_adjusts_each_test_on_its_own_row",)),
    Bug("Holm's adjusted p values on the wrong tests (sorted)", "train/reports/stats.py",
        "for t, r, pa in zip(tests, rej, p_adj):",
        "for t, r, pa in zip(tests, rej, sorted(p_adj)):",
        (_STATS_T + "test_holm_adjusts_each_test_on_its_own_row",)),
    Bug("a bootstrap CI of one arm, not of the paired difference", "train/reports/stats.py",
        "ci = bootstrap((d,), np.mean,",
        "ci = bootstrap((np.asarray(x, float),), np.mean,",
        (_STATS_T + "test_paired_bootstraps_the_differences_not_one_arm",)),
    Bug("a Wilcoxon test in one direction (greater)", "train/reports/stats.py",
        'alternative="two-sided"', 'alternative="greater"',
        (_STATS_T + "test_wilcoxon_is_two_sided_both_ways",)),
    Bug("a Wilcoxon test in one direction (less)", "train/reports/stats.py",
        'alternative="two-sided"', 'alternative="less"',
        (_STATS_T + "test_wilcoxon_is_two_sided_both_ways",)),
    Bug("Levene's test centred on the median", "train/reports/stats.py",
        'stats.levene(*groups, center="mean")', 'stats.levene(*groups, center="median")',
        (_STATS_T + "test_levene_is_centred_on_the_cell_means_of_skewed_cells",)),
    Bug("the ANOVA's Type II sums on unbalanced cells", "train/reports/stats.py",
        "sm.stats.anova_lm(model, typ=3, robust=robust)",
        "sm.stats.anova_lm(model, typ=2, robust=robust)",
        (_STATS_T + "test_anova_is_type_iii_on_unbalanced_cells",)),
    Bug("the ANOVA's Type III over treatment contrasts", "train/reports/stats.py",
        'model = ols(f"{dv} ~ C({a}, Sum) * C({b}, Sum)", data=df).fit()',
        'model = ols(f"{dv} ~ C({a}, Treatment) * C({b}, Treatment)", data=df).fit()',
        (_STATS_T + "test_anova_is_type_iii_on_unbalanced_cells",)),
    Bug("the formation study's PPO network with ReLU, not tanh", "train/formation_study.py",
        "activation_fn=th.nn.Tanh))", "activation_fn=th.nn.ReLU))",
        ("tests/platform/test_preset_wiring.py",)),
    Bug("the study's DDQN hidden layer with ReLU, not tanh", "agents/ddqn.py",
        "policy_kwargs=dict(net_arch=[64], activation_fn=th.nn.Tanh),",
        "policy_kwargs=dict(net_arch=[64], activation_fn=th.nn.ReLU),",
        ("tests/platform/test_preset_wiring.py",)),
    Bug("the manifest stops covering config.json", "train/trainer.py",
        'update_manifest(self.out, ["config.json"])', "update_manifest(self.out, [])",
        ("tests/reliability/test_checksum_coverage.py",)),
    Bug("a policy load stops checking config.json", "train/factory.py",
        'names = [zip_path.name, "config.json"]', "names = [zip_path.name]",
        ("tests/reliability/test_checksum_coverage.py",)),
    Bug("the physical evacuation's exit reward in info but not paid",
        "envs/evacuation/physical.py",
        "r = float(r_prog + r_exit + r_death + c.k_step + r_near)",
        "r = float(r_prog + r_death + c.k_step + r_near)",
        ("tests/platform/test_reward_terms.py::test_physical_evacuation_terms",)),
    Bug("the screening rule reading the burning, not the fiery, buildings",
        "train/reports/rescue_trials.py",
        'disc = [i for i, r in enumerate(base) if r["fiery_buildings"] >= threshold]',
        'disc = [i for i, r in enumerate(base) if r["burning_buildings"] >= threshold]',
        (RESCUE_RULES + "::test_screening_reads_the_fiery_buildings_the_report_names",)),
    Bug("dm_suite's action rows mapped to the live robots", "envs/dm_suite.py",
        "v = validate_action(self.par.action_space(a), action[i], a)",
        "v = validate_action(self.par.action_space(a), action[self.par.agents.index(a)], a)",
        ("tests/platform/test_dm_suite_mapping.py",)),
    Bug("the exported trajectories' velocity with the wrong sign", "envs/trajectory_io.py",
        "vel[1:] = pos[1:] - pos[:-1]", "vel[1:] = pos[:-1] - pos[1:]",
        ("tests/evacuation/test_trajectory_export.py",)),
    Bug("civilians hurt in buildings that no longer burn", "envs/rescue/sim.py",
        "now = hurt & inside & (f >= 1) & (f <= 3)", "now = hurt & inside & (f >= 1)",
        (RESCUE_RULES + "::test_fire_injuries_only_while_the_building_burns",)),
    Bug("neighbor taking the farthest other brigade's target", "envs/rescue/behaviors.py",
        "k = others[int(np.argmin(d))]", "k = others[int(np.argmax(d))]",
        (RESCUE_RULES + "::test_neighbor_takes_the_target_of_the_nearest_other_brigade",)),
    Bug("neighbor counting a brigade whose target no longer burns",
        "envs/rescue/behaviors.py",
        "if k != brigade and sim.br_target[k] >= 0 and sim.is_burning(sim.br_target[k])]",
        "if k != brigade and sim.br_target[k] >= 0]",
        (RESCUE_RULES + "::test_neighbor_takes_the_target_of_the_nearest_other_brigade",)),
    Bug("L_RP's penalty only when a civilian burnt and the fires grew",
        "agents/rescue/learners.py", "penalty = burnt or grew", "penalty = burnt and grew",
        (RESCUE_RULES + "::test_lrp_learn_gives_the_seeds_reward_and_penalty",)),
    Bug("L_RP's penalty when the fires did not shrink", "agents/rescue/learners.py",
        'grew = len(sim.burning_idx) > before["burning"]',
        'grew = len(sim.burning_idx) >= before["burning"]',
        (RESCUE_RULES + "::test_lrp_learn_gives_the_seeds_reward_and_penalty",)),
    Bug("L_RP's penalty step as the seed prints it (cases swapped)",
        "agents/rescue/learners.py", "new[i] = (1 - self.b) * p[i]",
        "new[i] = self.b / (r - 1) + (1 - self.b) * p[i]",
        (RESCUE_RULES + "::test_lrp_learn_gives_the_seeds_reward_and_penalty",)),
)
