"""Planning: OMPL seeds, trajectory optimisation, exact verification, IK, results."""
