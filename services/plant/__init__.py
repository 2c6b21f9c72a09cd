"""Plant service: the loop's clock. Backed by the ScaraPlant FMU or the robot's board."""
