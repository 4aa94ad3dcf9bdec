"""The one-off script that added su's ``sgd_steps`` option to the committed su run
folders; kept as the record of how their ``config.json`` was rewritten, run once:

    python -m experiments.tools.migrate_su_options [ROOT ...]    # default: results

su's option group gained ``sgd_steps`` (Adam steps after each env step); every su
run saved before it took one, the only schedule the code had. For every
``ROOT/**/config.json`` with an su run whose options lack the field, this script
sets it to 1, checks that the run then parses strictly (``RunPlan.from_config``
gives back the same config) and writes the file back. Nothing else changes. A
folder already in the new form is left as it is; a folder that cannot be rewritten
is named, and nothing is written while any can't.
"""

from __future__ import annotations

import sys
from pathlib import Path

from experiments.command import folder
from experiments.command.plan import RunPlan
from experiments.command.records import read_json, write_json

ADDED = {"sgd_steps": 1}


def migrated(config: dict, added: dict = ADDED) -> dict | None:
    """``config`` with the su runs' new options (``added``) filled in; None if none
    lacks them."""
    changed = False
    runs = []
    for run in config["runs"]:
        static = run["static"]
        missing = {k: v for k, v in added.items() if k not in static["options"]}
        if static["agent"] == "su" and missing:
            options = {**static["options"], **missing}
            run = {**run, "static": {**static, "options": options}}
            changed = True
        runs.append(run)
    return {**config, "runs": runs} if changed else None


def main(argv: list[str], added: dict = ADDED) -> int:
    """Rewrites every ``config.json`` under the roots in ``argv`` whose su runs lack
    an option of ``added``; 2 (nothing written) if any cannot be rewritten."""
    return rewrite(argv, lambda config: migrated(config, added))


def rewrite(argv: list[str], migrate) -> int:
    """Rewrites every ``config.json`` under the roots in ``argv`` (default:
    results) that ``migrate`` changes (``migrate(config) -> new config | None``),
    once each of its runs parses strictly back to itself; 2 (nothing written) if any
    cannot be rewritten, each such folder named."""
    roots = [Path(a) for a in argv] or [Path("results")]
    rewrites, errors = [], []
    for root in roots:
        for path in sorted(root.rglob(folder.CONFIG)):
            try:
                new = migrate(read_json(path))
                if new is None:
                    continue
                for run in new["runs"]:
                    if RunPlan.from_config(run).config() != run:
                        raise ValueError("it does not parse back to itself")
            except (KeyError, TypeError, ValueError) as error:
                errors.append(f"{path}: {error}")
                continue
            rewrites.append((path, new))
    if errors:
        for line in errors:
            print(f"error: {line}", file=sys.stderr)
        print("nothing written", file=sys.stderr)
        return 2
    for path, new in rewrites:
        write_json(path, new)
        print(f"rewrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
