"""Shipped policy checkpoints: ``dacoop.pt`` (DACOOP, the default) and ``d3qn.pt`` (the D3QN
baseline), with how each was trained in docs/results.md."""
