"""Backends that evaluate F_n: the CasADi virtual machine and the generated C."""
