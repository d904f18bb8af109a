"""The simulated robot cell (library, not a service): cable, table, grippers, camera, ground truth.

Imported only by the sim motion and sim sensing services and by tools that make data or
evaluate. The policy and perception never import it.
"""

import os

# offscreen rendering on the CPU; must be chosen before mujoco is first imported
os.environ.setdefault("MUJOCO_GL", "egl")
