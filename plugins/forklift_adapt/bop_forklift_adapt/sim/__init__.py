"""Simulator of the ADAPT forklift yard (paper 5.1.1): kinematics, forks, pallets, sensors."""
