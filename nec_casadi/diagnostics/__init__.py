"""Diagnostics: observability Grammians, Hessian sensitivity, covariance."""
