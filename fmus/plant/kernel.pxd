# The C types of kernel.py, for its ahead-of-time compilation by Cython in pure-Python mode:
# Cython reads this file beside kernel.py and compiles kernel.py's own functions with these
# signatures. kernel.py stays plain Python (and numba) source; this file holds no arithmetic.
# dmservo/kernel_aot.py runs the build and documents its directives (no bounds or wrap-around
# checks: the kernel's offsets are in range by its layout; C pow; Python's division, on purpose).
#
# Keep it in step with kernel.py: a function missing here is compiled as a Python function (slow
# but correct); a signature that no longer matches is a compile error at `dmservo build`.
# tests/test_plant_kernel.py compares the compiled kernel with the Python and numba ones.
#
# Containers: float64 arrays as double[::1] (const where the kernel only reads them), int64
# arrays (modes, counters) as int64_t[::1]. The layout and tableau constants below become C
# constants, invisible from Python; those that Python code reads (PARAM_NAMES, N_PARAMS,
# N_STATES, WORK_SIZE, the status codes, the step-size control constants) stay Python globals.
# The functions are not noexcept: an exception (a zero divisor) reaches the caller.
cimport cython
# math.sin, math.exp, ... in kernel.py become the C library's functions, not Python calls
from libc cimport math
from libc.stdint cimport int64_t

cdef double EXACT
cdef Py_ssize_t P_J_1, P_J_2, P_J_M, P_B_1, P_B_2, P_B_M, P_K_0, P_K_A, P_K_W, P_C_0, P_C_A, P_C_W
cdef Py_ssize_t P_ALPHA, P_W, P_R, P_L, P_C_E, P_K_D, P_F_C, P_F_S, P_OMEGA_S, P_DELTA, P_U_MAX, P_R_SMOOTH
cdef Py_ssize_t P_K_B, P_BACKLASH_MODEL, P_FRICTION_MODEL
cdef Py_ssize_t TH1, W1, TH2, W2, THM, WM, I1, I2
cdef Py_ssize_t C1, C2, S1, S2
cdef Py_ssize_t W_K, W_XN, W_Y, W_XD, W_GO, W_GN, W_GT
cdef double A21, A31, A32, A41, A42, A43, A51, A52, A53, A54, A61, A62, A63, A64, A65
cdef double B1, B3, B4, B5, B6, CC2, CC3, CC4, CC5, E1, E3, E4, E5, E6, E7
cdef double DENSE[28]

cpdef double stiffness(double t, const double[::1] P)
cpdef double damping(double t, const double[::1] P)
cpdef double contact_torque(double z, double z_dot, double k, double c, const double[::1] P, int64_t mode)
cpdef double stribeck_level(double omega, const double[::1] P)
cpdef double friction_torque(double omega, const double[::1] P, int64_t slip)
cpdef double bias_voltage(const double[::1] P)
cpdef (double, double) drive_voltages(double u, const double[::1] P)
cpdef (double, double) contact_torques(double t, const double[::1] x, Py_ssize_t xo, const double[::1] P,
                                       const int64_t[::1] modes)
cpdef void rhs(double t, const double[::1] x, Py_ssize_t xo, double[::1] out, Py_ssize_t oo, double u,
               double T_d, const double[::1] P, const int64_t[::1] modes)
cpdef (double, double) contact_gaps(double z, double z_dot, double k, double c, double alpha)
cpdef void event_values(double t, const double[::1] x, Py_ssize_t xo, const double[::1] P,
                        const int64_t[::1] modes, double[::1] g, Py_ssize_t go)
cpdef void switch_mode(double t, double[::1] x, Py_ssize_t xo, const double[::1] P, int64_t[::1] modes,
                       Py_ssize_t which)
cpdef void initial_modes(double t, const double[::1] x, Py_ssize_t xo, const double[::1] P,
                         int64_t[::1] modes)
# typed here: type inference alone leaves a float accumulator started at 0.0 a Python object
@cython.locals(acc=double, r=double)
cpdef double dopri_step(double t, const double[::1] x, double h, double u, double T_d, const double[::1] P,
                        const int64_t[::1] modes, double rtol, double atol, double[::1] W)
cpdef void dense(const double[::1] x, double h, double theta, double[::1] W)
cpdef (double, Py_ssize_t) locate(double t, const double[::1] x, double h, const double[::1] P,
                                  const int64_t[::1] modes, double event_tol, double[::1] W)
# typed here: the step-size constants are Python globals (read by integrator.py), and without the
# declarations inference would make every local they touch a Python object
@cython.locals(t=double, h=double, hs=double, err=double, factor=double, span=double, t_new=double,
               t_ev=double, steps=Py_ssize_t, events=Py_ssize_t, which=Py_ssize_t, last=bint)
cpdef Py_ssize_t advance(double t_end, double u, double T_d, const double[::1] P, double rtol, double atol,
                         double h_max, double event_tol, double[::1] S, double[::1] x, int64_t[::1] modes,
                         int64_t[::1] N, double[::1] W) except -1
