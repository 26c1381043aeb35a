"""Numerics shared by the stack and the plugins: the SLIP template, the single-rigid-body model,
dense QPs, rotations and the rigid-body terms."""
