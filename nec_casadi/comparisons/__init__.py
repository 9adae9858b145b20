"""Comparisons in Ipopt: constrained (4.3)-(4.4), bundle adjustment, normalized."""
