"""pytest plugin of the mutation runs (tools/mutation.py copies it next to the mutants).

Loaded with ``-p maslam_mutation_plugin`` in every pytest call mutmut makes. It loads a
hypothesis profile for the settings the tests leave open (those set by a test's own
``@settings`` win):

- no example database: a failing example saved under one mutant must not be replayed
  against the next one (verdicts would depend on the order the mutants ran in);
- derandomised: the same examples every run, so a report can be compared with the last;
- no shrinking: a mutant is killed by the first failing example, shrinking it only
  costs time.
"""

from hypothesis import Phase, settings

settings.register_profile(
    "maslam-mutation",
    database=None,
    derandomize=True,
    deadline=None,
    print_blob=False,
    phases=[Phase.explicit, Phase.reuse, Phase.generate],
)
settings.load_profile("maslam-mutation")


def pytest_collection_modifyitems(items):
    """Fast tests first, so a mutant is usually killed before the slow fuzz tests start
    (a stable sort: the order within each group, and so module fixtures, is kept).
    Verdicts do not depend on it: a surviving mutant runs every test either way."""
    items.sort(
        key=lambda item: 2 if "test_fuzz" in item.nodeid else 0 if "kill_" in item.nodeid else 1
    )
