"""Shipped policy checkpoints: ``dacoop.pt``, the DACOOP policy loaded by ``--policy default``
(how it was trained and how well it does: docs/results.md). The D3QN baseline (``d3qn``)
does not ship yet: its training run has not learned to avoid collisions (docs/results.md)."""
