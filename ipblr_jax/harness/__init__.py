"""The harness that runs long jobs around the library's training program.

The chunked host loop (:mod:`~ipblr_jax.harness.runner`), the host-side record of a
run (:mod:`~ipblr_jax.harness.history`), checkpoints and snapshots, resource estimates
and multi-process sharding. The library (``ipblr_jax`` outside this package) never
imports it: a user who trains with :func:`ipblr_jax.make_train` needs none of it.
"""
