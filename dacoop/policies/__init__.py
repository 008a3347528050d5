"""Shipped policy checkpoints: ``dacoop.pt``, the DACOOP policy loaded by ``--policy default``,
and ``d3qn.pt``, the paper's D3QN baseline (24 turns) loaded by ``--policy d3qn``. How each
was trained and how well it does: docs/results.md."""
