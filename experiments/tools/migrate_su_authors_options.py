"""The one-off script that added su's options for its authors' protocol to the
committed su run folders; kept as the record of how their ``config.json`` was
rewritten, run once:

    python -m experiments.tools.migrate_su_authors_options [ROOT ...]   # results

su's option group gained ``psi``, ``ties``, ``target_net``, ``schedule`` and
``phi_init`` (the authors' tabular psi, random ties, online targets, Adam steps at
each episode's end and their initialisation of phi). Every su run saved before them
ran the one path the code had, each option's default: ``psi=mlp ties=first
target_net=copied schedule=step phi_init=lecun``. For every ``ROOT/**/config.json``
with an su run whose options lack them, this script fills them in, checks that the run
then parses strictly back to itself and writes the file back
(:func:`experiments.tools.migrate_su_options.main`, with these options). Nothing else
changes; a folder already in the new form is left as it is.
"""

from __future__ import annotations

import sys

from experiments.tools import migrate_su_options

ADDED = {
    "psi": "mlp",
    "ties": "first",
    "target_net": "copied",
    "schedule": "step",
    "phi_init": "lecun",
}

if __name__ == "__main__":
    sys.exit(migrate_su_options.main(sys.argv[1:], ADDED))
