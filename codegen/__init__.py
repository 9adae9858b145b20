"""C code generation for nec-casadi: CasADi kernels plus a standalone C Riemannian Newton solver."""
