"""What drives the pursuers: the APF controllers, the safety shield and the endgame planner (not
part of DACOOP), the Q-network and its checkpoints (policy), and evaluation over many episodes."""
