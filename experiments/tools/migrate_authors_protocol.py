"""The one-off script that added the keys of su's authors' protocol to the committed
run folders; kept as the record of how their ``config.json`` was rewritten, run once:

    python -m experiments.tools.migrate_authors_protocol [ROOT ...]   # results

:class:`ipblr_jax.harness.runner.RunSpec` gained ``solve_tests`` (the early stop also
waits for that many greedy tests in a row that solve; 0: bsuite's rule alone), and
su's options ``block`` (null: the block its schedule implies). Every run saved before
them stopped on bsuite's rule alone, ``solve_tests=0``, and every su run had the block
its schedule implied, ``block=null``. For every ``ROOT/**/config.json`` whose runs
lack them, this script sets them (``solve_tests`` after ``solve_return``, where the
config puts it), checks that each run then parses strictly back to itself
(``RunPlan.from_config``) and writes the file back. Nothing else changes. A folder
already in the new form is left as it is; a folder that cannot be rewritten is
named, and nothing is written while any can't.
"""

from __future__ import annotations

import sys

from experiments.tools import migrate_su_options

SU_ADDED = {"block": None}


def migrated(config: dict) -> dict | None:
    """``config`` with ``solve_tests: 0`` in each run that lacks it and su's
    ``block: null`` in each su run that lacks it; None if none lacks either."""
    su = migrate_su_options.migrated(config, SU_ADDED)
    changed = su is not None
    config = su or config
    runs = []
    for run in config["runs"]:
        if "solve_tests" not in run:
            run = {
                name: value
                for key, old in run.items()
                for name, value in (
                    [(key, old), ("solve_tests", 0)]
                    if key == "solve_return"
                    else [(key, old)]
                )
            }
            if "solve_tests" not in run:
                raise ValueError("a run without solve_return")
            changed = True
        runs.append(run)
    return {**config, "runs": runs} if changed else None


def main(argv: list[str]) -> int:
    """Rewrites every ``config.json`` under the roots in ``argv`` whose runs lack
    ``solve_tests`` or su's ``block``; 2 (nothing written) if any cannot be
    rewritten (:func:`experiments.tools.migrate_su_options.rewrite`)."""
    return migrate_su_options.rewrite(argv, migrated)


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
