"""The motion service: the paper's primitives, on the simulated world or a real robot."""
