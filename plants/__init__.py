"""Plant models as co-simulation blocks (2-DOF arm; PyBullet Panda)."""
