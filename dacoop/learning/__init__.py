"""Training: the run folder's files (runs), prioritised replay, the D3QN update (learner), the
training loop (train), and `dacoop report`."""
