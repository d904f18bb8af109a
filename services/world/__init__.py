"""The simulated robot cell (library, not a service): cable, table, grippers, camera, ground truth.

Imported only by the sim motion and sim sensing services and by tools that make data or
evaluate. The policy and perception never import it.
"""
