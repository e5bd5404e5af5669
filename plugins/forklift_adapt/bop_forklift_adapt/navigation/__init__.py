"""Navigation: Hybrid A* over the articulated kinematics, tracked by the base controller."""
