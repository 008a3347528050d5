"""The simulated world, bottom to top: the spec's constants (params), plane geometry, arenas,
the release's sampled boundary (obstacle_points), the pymunk world (physics), the potential
field and wall following (forces), the evader, observations, rewards, what one step would do
(lookahead), the environment (env) and its PettingZoo adapter. Nothing here imports torch,
viser, cv2 or serial."""
