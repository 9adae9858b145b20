"""Solvers: initialization, the motion manifold, Riemannian Newton, estimation."""
