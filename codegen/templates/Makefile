# Builds the static library libnec.a and the example program nec_solve.
# C99, the C standard library and libm only.  `make check` runs the sample.
CC ?= cc
CFLAGS ?= -O3
CFLAGS += -std=c99 -Wall
AR ?= ar

OBJ = nec_solver.o nec_partial.o nec_kernels.o

all: libnec.a nec_solve

nec_kernels.o: nec_kernels.c nec_kernels.h nec_config.h
	$(CC) $(CFLAGS) -c nec_kernels.c -o $@

nec_solver.o: nec_solver.c nec_solver.h nec_internal.h nec_kernels.h nec_config.h
	$(CC) $(CFLAGS) -c nec_solver.c -o $@

nec_partial.o: nec_partial.c nec_solver.h nec_internal.h nec_kernels.h nec_config.h
	$(CC) $(CFLAGS) -c nec_partial.c -o $@

libnec.a: $(OBJ)
	$(AR) rcs $@ $(OBJ)

nec_solve: nec_solve_main.c nec_solver.h nec_config.h libnec.a
	$(CC) $(CFLAGS) nec_solve_main.c libnec.a -lm -o $@

check: nec_solve
	./nec_solve < sample_input.txt

clean:
	rm -f $(OBJ) libnec.a nec_solve

.PHONY: all check clean
