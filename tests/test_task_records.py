"""One record per task (tasks.TaskSpec): the study's bags, the plots' order, the on-policy rollout size and the
expert's budget are all read from it, so a new task is one TASKS entry plus its data."""

from __future__ import annotations

import dataclasses
from pathlib import Path

from dac_ros import config
from dac_ros.config import config_for
from dac_ros.experiments import plan, plots, study
from dac_ros.tasks import TASKS, TEST_TASKS, TaskSpec

ROOT = Path(__file__).resolve().parent.parent


def test_every_paper_task_names_a_shipped_bag_and_the_study_reads_it_from_the_record():
    assert plan.PAPER_TASKS == tuple(TASKS)
    for name, spec in TASKS.items():
        assert spec.env_id == name and (ROOT / spec.bag).is_dir(), spec.bag
        assert plan.DEMO_BAGS[name] == spec.bag


def test_a_new_task_entry_reaches_the_plots_order_and_the_on_policy_rollout(monkeypatch):
    extra = TaskSpec("Swimmer-v5", 1.0, 10.0, 1.5, 128, 100.0, 25, rollout_steps=2500)
    monkeypatch.setitem(TASKS, "Swimmer-v5", extra)
    monkeypatch.setattr(plots, "_TASK_ORDER", tuple(TASKS))
    assert plots._task_key("Swimmer-v5") == (len(TASKS) - 1, "Swimmer-v5")
    assert config_for("gail", "Swimmer-v5").rollout_steps == 2500
    assert config_for("dac", "Swimmer-v5").batch_size == 128  # Table 1's batch from the same record
    assert [config_for("pofd", t).rollout_steps for t in ("Hopper-v5", "Ant-v5", "Humanoid-v5")] == [1000, 5000, 5000]


def test_no_second_table_of_task_facts_is_left():
    fields = {f.name for f in dataclasses.fields(TaskSpec)}
    assert {"bag", "expert_steps", "expert_hidden", "rollout_steps"} <= fields
    for module in (config, study, plots):
        assert not hasattr(module, "ONPOLICY_ROLLOUT_STEPS")
    import dac_ros.experiments.experts as experts

    assert not hasattr(experts, "EXPERT_SETTINGS")
    assert TEST_TASKS["InvertedPendulum-v5"].expert_hidden == (64, 64)


def test_one_record_per_method_and_every_table_is_derived_from_it():
    import pytest

    from dac_ros.experiments import methods

    names = [m.name for m in methods.CATALOGUE]
    assert len(names) == len(set(names))
    for table in (methods.METHODS, methods.COST_TIER, methods.COLORS, methods.LABELS):
        assert list(table) == names  # nothing missing (a KeyError at plan time before), nothing extra
    assert set(methods.FIG1_METHODS) == {"dac", "sac", "gail", "pofd", "pofd_bc", "ddpgfd"}
    kinds = (methods.FIG1_METHODS, methods.ABLATIONS, methods.VARIANTS, methods.MODERN)
    assert sorted(n for k in kinds for n in k) == sorted(names)  # each method in exactly one group
    assert set(methods.SCREENING) <= set(methods.VARIANTS)
    assert study.METHODS is methods.METHODS and plots.COLORS is methods.COLORS
    for algorithm, overrides in methods.METHODS.values():
        config_for(algorithm, "Hopper-v5", overrides)  # every override is a field of its algorithm's config
    with pytest.raises(ValueError, match="kind"):
        methods.Method("x", "dac", "figure-9", 2, "#000000", "X")
