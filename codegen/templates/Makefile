# Builds the static library libnec.a and the example program nec_solve.
# C99, the C standard library and libm only.  `make check` runs the sample.
CC ?= cc
CFLAGS ?= -O3
CFLAGS += -std=c99 -Wall
AR ?= ar

# the library's sources in the order of LIBRARY_SOURCES (codegen/generate.py)
OBJ = nec_linalg.o nec_eigen.o nec_objective.o nec_assemble.o nec_newton.o nec_select.o \
      nec_select_noise.o nec_noise_forms.o nec_pixels.o nec_composed_jets.o nec_visibility.o \
      nec_triangulation.o nec_corrected_points.o nec_measured_lanes2.o nec_chart.o nec_chart_motion.o \
      nec_corrected.o nec_corrected_newton.o nec_initialize.o nec_rotation_only.o nec_pair_scores.o nec_estimate.o nec_kernels.o

all: libnec.a nec_solve

nec_kernels.o: nec_kernels.c nec_kernels.h nec_config.h
	$(CC) $(CFLAGS) -c nec_kernels.c -o $@

nec_linalg.o: nec_linalg.c nec_solver.h nec_internal.h nec_config.h
	$(CC) $(CFLAGS) -c nec_linalg.c -o $@

nec_eigen.o: nec_eigen.c nec_solver.h nec_internal.h nec_config.h
	$(CC) $(CFLAGS) -c nec_eigen.c -o $@

nec_objective.o: nec_objective.c nec_solver.h nec_internal.h nec_dense.h nec_point_terms.h nec_point_terms_m2.h \
                 nec_kernels.h nec_config.h
	$(CC) $(CFLAGS) -c nec_objective.c -o $@

nec_assemble.o: nec_assemble.c nec_solver.h nec_internal.h nec_config.h
	$(CC) $(CFLAGS) -c nec_assemble.c -o $@

nec_newton.o: nec_newton.c nec_solver.h nec_internal.h nec_dense.h nec_config.h
	$(CC) $(CFLAGS) -c nec_newton.c -o $@

nec_select.o: nec_select.c nec_solver.h nec_internal.h nec_select.h nec_config.h
	$(CC) $(CFLAGS) -c nec_select.c -o $@

nec_select_noise.o: nec_select_noise.c nec_solver.h nec_internal.h nec_select.h nec_config.h
	$(CC) $(CFLAGS) -c nec_select_noise.c -o $@

nec_noise_forms.o: nec_noise_forms.c nec_solver.h nec_internal.h nec_config.h
	$(CC) $(CFLAGS) -c nec_noise_forms.c -o $@

nec_pixels.o: nec_pixels.c nec_solver.h nec_internal.h nec_config.h
	$(CC) $(CFLAGS) -c nec_pixels.c -o $@

nec_composed_jets.o: nec_composed_jets.c nec_solver.h nec_internal.h nec_config.h
	$(CC) $(CFLAGS) -c nec_composed_jets.c -o $@

nec_visibility.o: nec_visibility.c nec_solver.h nec_internal.h nec_kernels.h nec_config.h
	$(CC) $(CFLAGS) -c nec_visibility.c -o $@

nec_triangulation.o: nec_triangulation.c nec_solver.h nec_internal.h nec_config.h
	$(CC) $(CFLAGS) -c nec_triangulation.c -o $@

nec_corrected_points.o: nec_corrected_points.c nec_solver.h nec_internal.h nec_dense.h nec_config.h
	$(CC) $(CFLAGS) -c nec_corrected_points.c -o $@

nec_measured_lanes2.o: nec_measured_lanes2.c nec_solver.h nec_internal.h nec_config.h
	$(CC) $(CFLAGS) -c nec_measured_lanes2.c -o $@

nec_chart.o: nec_chart.c nec_solver.h nec_internal.h nec_dense.h nec_kernels.h nec_config.h
	$(CC) $(CFLAGS) -c nec_chart.c -o $@

nec_chart_motion.o: nec_chart_motion.c nec_solver.h nec_internal.h nec_config.h
	$(CC) $(CFLAGS) -c nec_chart_motion.c -o $@

nec_corrected.o: nec_corrected.c nec_solver.h nec_internal.h nec_dense.h nec_corrected_kkt.h \
                 nec_corrected_lanes2.h nec_config.h
	$(CC) $(CFLAGS) -c nec_corrected.c -o $@

nec_corrected_newton.o: nec_corrected_newton.c nec_solver.h nec_internal.h nec_config.h
	$(CC) $(CFLAGS) -c nec_corrected_newton.c -o $@

nec_initialize.o: nec_initialize.c nec_solver.h nec_internal.h nec_init_svd.h nec_config.h
	$(CC) $(CFLAGS) -c nec_initialize.c -o $@

nec_rotation_only.o: nec_rotation_only.c nec_solver.h nec_internal.h nec_config.h
	$(CC) $(CFLAGS) -c nec_rotation_only.c -o $@

nec_pair_scores.o: nec_pair_scores.c nec_solver.h nec_internal.h nec_pair_residuals.h nec_pair_lstsq.h \
                   nec_config.h
	$(CC) $(CFLAGS) -c nec_pair_scores.c -o $@


nec_estimate.o: nec_estimate.c nec_solver.h nec_internal.h nec_config.h
	$(CC) $(CFLAGS) -c nec_estimate.c -o $@

libnec.a: $(OBJ)
	$(AR) rcs $@ $(OBJ)

nec_solve: nec_solve_main.c nec_solver.h nec_config.h libnec.a
	$(CC) $(CFLAGS) nec_solve_main.c libnec.a -lm -o $@

check: nec_solve
	./nec_solve < sample_input.txt

clean:
	rm -f $(OBJ) libnec.a nec_solve

.PHONY: all check clean
