"""C templates of the generated solver (package data: *.c, *.h, Makefile)."""
