"""The 7-DOF Franka Emika Panda: URDF with the identified dynamics (Gaz et al. 2019),
friction, Pinocchio model terms, and the PyBullet plant block."""
