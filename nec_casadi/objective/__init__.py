"""The objective F_n (4.18): CasADi Functions, constraint selection, visibility."""
