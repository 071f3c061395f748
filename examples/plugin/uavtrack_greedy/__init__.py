"""Example uavtrack plug-in: the "greedy" planner and the "random_search" NMPC backend."""
