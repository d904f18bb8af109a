"""The sensing service: camera frames on request (rendered simulation, real camera, or files)."""
