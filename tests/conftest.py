"""How the suite is spread over pytest-xdist's workers: the longest tests start first.

pytest-xdist hands tests out in collection order. The few tests below take 20-100 s each (a
fresh clone on a quiet 2-core machine, docs/performance.md); collected late, one of them would
still run after every other test had finished, with the other core idle. Started first (the
longest-processing-time rule), the many short tests fill both cores to the end. Only the
order changes: every test runs, with its own fixtures, as before.
"""

from __future__ import annotations

import pytest

#: Test functions (file::name, parameters aside), longest first, as measured.
LONGEST_FIRST = (
    "tests/test_notebooks.py::test_smoke_profile_end_to_end_every_experiment_figure_is_written",
    # The Ray group runs on one worker, one test after the other (pyproject addopts).
    "tests/test_sweep.py::test_interrupted_local_sweep_resumes_to_the_results_of_an_uninterrupted_ray_sweep",
    "tests/test_sweep.py::test_ray_records_a_failed_and_a_killed_job_and_the_others_go_on",
    "tests/test_faults.py::test_sweep_killed_at_a_write_boundary_resumes_to_the_uninterrupted_results",
    "tests/test_faults.py::test_train_killed_at_a_write_boundary_resumes_to_the_uninterrupted_run",
    "tests/test_sweep.py::test_failed_and_killed_jobs_are_recorded_and_the_others_go_on",
    "tests/test_group.py::test_a_sweep_trains_seed_groups_with_the_same_results",
    "tests/test_analysis.py::test_the_paper_hopper_notebook_on_the_shipped_results_writes_legible_figures",
    "tests/test_sweep.py::test_a_table_of_an_earlier_version_is_evaluated_again_and_the_dry_run_says_so",
)


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    rank = {name: i for i, name in enumerate(LONGEST_FIRST)}
    # A stable sort: every other test keeps its place, after the listed ones.
    items.sort(key=lambda item: rank.get(item.nodeid.split("[")[0], len(rank)))
