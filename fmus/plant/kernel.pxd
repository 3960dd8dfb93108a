# The C types of kernel.py, for its ahead-of-time compilation by Cython in pure-Python mode:
# Cython reads this file beside kernel.py and compiles kernel.py's own functions with these
# signatures. kernel.py stays plain Python source; this file holds no arithmetic.
# dmservo/build/aot.py runs the build and documents its directives (no bounds or wrap-around checks: the
# kernel's offsets are in range by its layout; C pow; C division).
#
# Keep it in step with kernel.py: a function missing here is compiled as a Python function (slow
# but correct); a signature that no longer matches is a compile error at the build.
# tests/unit/test_plant_kernel.py compares the compiled kernel with the Python one.
#
# Containers: C arrays (double *, int64_t * for the modes and counters), owned by a Plant; const
# where the kernel only reads them. The kernel's functions run without the GIL and raise nothing
# (noexcept nogil): a non-finite result is what the integrator and the FMU's step check for. The
# layout, tableau and step-control constants become C constants, invisible from Python (Python
# code reads them from the plain module, the same source).
cimport cython
# math.sin, math.exp, ... in kernel.py become the C library's functions, not Python calls
from libc cimport math
from libc.stdint cimport int64_t
from libc.stdlib cimport calloc, free
include "dmservo_fast.pxi"

cdef double EXACT, _INF
cdef Py_ssize_t P_J_1, P_J_2, P_J_M, P_B_1, P_B_2, P_B_M, P_K_0, P_K_A, P_K_W, P_C_0, P_C_A, P_C_W
cdef Py_ssize_t P_ALPHA, P_W, P_R, P_L, P_C_E, P_K_D, P_F_C, P_F_S, P_OMEGA_S, P_DELTA, P_U_MAX, P_R_SMOOTH
cdef Py_ssize_t P_K_B, P_BACKLASH_MODEL, P_FRICTION_MODEL, N_PARAMS
cdef Py_ssize_t TH1, W1, TH2, W2, THM, WM, I1, I2, N_STATES
cdef Py_ssize_t C1, C2, S1, S2
cdef Py_ssize_t W_K, W_XN, W_Y, W_XD, W_GO, W_GN, W_GT, WORK_SIZE
cdef int OK, ERR_TOO_MANY_STEPS, ERR_NOT_FINITE, ERR_STEP_UNDERFLOW, ERR_TOO_MANY_EVENTS
cdef int ERR_NOT_CONTIGUOUS, ERR_STATE_NOT_FINITE, ERR_OUTPUT_NOT_FINITE
cdef Py_ssize_t N_OUTPUTS, MAX_STEPS_PER_CALL, MAX_EVENTS_PER_CALL
cdef double SAFETY, MIN_FACTOR, MAX_FACTOR
cdef double A21, A31, A32, A41, A42, A43, A51, A52, A53, A54, A61, A62, A63, A64, A65
cdef double B1, B3, B4, B5, B6, CC2, CC3, CC4, CC5, E1, E3, E4, E5, E6, E7
cdef double DENSE[28]

cdef double stiffness(double t, const double *P) noexcept nogil
cdef double damping(double t, const double *P) noexcept nogil
cdef double contact_torque(double z, double z_dot, double k, double c, const double *P, int64_t mode) noexcept nogil
cdef double stribeck_level(double omega, const double *P) noexcept nogil
cdef double friction_torque(double omega, const double *P, int64_t slip) noexcept nogil
cdef double bias_voltage(const double *P) noexcept nogil
cdef (double, double) drive_voltages(double u, const double *P) noexcept nogil
cdef (double, double) contact_torques(double t, const double *x, Py_ssize_t xo, const double *P,
                                      const int64_t *modes) noexcept nogil
@cython.locals(exact_f=bint)
cdef void rhs(double t, const double *x, Py_ssize_t xo, double *out, Py_ssize_t oo, double u,
              double T_d, const double *P, const int64_t *modes) noexcept nogil
cdef (double, double) contact_gaps(double z, double z_dot, double k, double c, double alpha) noexcept nogil
cdef void event_values(double t, const double *x, Py_ssize_t xo, const double *P,
                       const int64_t *modes, double *g, Py_ssize_t go) noexcept nogil
cdef void switch_mode(double t, double *x, Py_ssize_t xo, const double *P, int64_t *modes,
                      Py_ssize_t which) noexcept nogil
cdef void initial_modes(double t, const double *x, Py_ssize_t xo, const double *P, int64_t *modes) noexcept nogil
@cython.locals(acc=double, r=double)
cdef double dopri_step(double t, const double *x, double h, double u, double T_d, const double *P,
                       const int64_t *modes, double rtol, double atol, double *W) noexcept nogil
cdef void dense(const double *x, double h, double theta, double *W) noexcept nogil
cdef (double, Py_ssize_t) locate(double t, const double *x, double h, const double *P,
                                 const int64_t *modes, double event_tol, double *W) noexcept nogil
@cython.locals(t=double, h=double, hs=double, err=double, factor=double, span=double, t_new=double,
               t_ev=double, steps=Py_ssize_t, events=Py_ssize_t, which=Py_ssize_t, last=bint)
cdef int advance(double t_end, double u, double T_d, const double *P, double rtol, double atol,
                 double h_max, double event_tol, double *S, double *x, int64_t *modes,
                 int64_t *N, double *W, double *xc, int64_t *mc) noexcept nogil


cdef inline double *_new_doubles(Py_ssize_t n) except NULL:
    cdef double *p = <double *>calloc(n, sizeof(double))
    if p == NULL:
        raise MemoryError()
    return p


cdef inline int64_t *_new_int64s(Py_ssize_t n) except NULL:
    cdef int64_t *p = <int64_t *>calloc(n, sizeof(int64_t))
    if p == NULL:
        raise MemoryError()
    return p


cdef inline void _free(void *p) noexcept:
    free(p)


cdef double *floats(Py_ssize_t n) except NULL
cdef int64_t *ints(Py_ssize_t n) except NULL
cdef int _index(Py_ssize_t i, Py_ssize_t n) except -1
cdef int _plant_step(void *model, double t, double h) noexcept nogil


@cython.final
cdef class Plant:
    cdef double *P
    cdef double *x
    cdef int64_t *modes
    cdef double *S
    cdef int64_t *N
    cdef double *W
    cdef double *xc
    cdef int64_t *mc
    cdef double *dx
    cdef double *g
    cdef double *V
    cdef Py_ssize_t vr_u, vr_T_d
    cdef int64_t *vr_out
    cdef public double rtol, atol, h_max, event_tol
    cpdef double parameter(self, Py_ssize_t i) except? -1.0
    cpdef double state(self, Py_ssize_t i) except? -1.0
    cpdef int set_state(self, Py_ssize_t i, double value) except -1
    cpdef int64_t mode(self, Py_ssize_t j) except? -1
    cpdef int set_mode(self, Py_ssize_t j, int64_t value) except -1
    cpdef double scalar(self, Py_ssize_t i) except? -1.0
    cpdef int set_scalar(self, Py_ssize_t i, double value) except -1
    cpdef int64_t counter(self, Py_ssize_t i) except? -1
    cpdef int set_counter(self, Py_ssize_t i, int64_t value) except -1
    cpdef int advance_to(self, double t_end, double u, double T_d) noexcept
    cpdef void init_modes(self) noexcept
    cpdef (double, double) torques(self) noexcept
    cpdef int switch(self, Py_ssize_t which) except -1
    @cython.locals(tau1=double, tau2=double)
    cpdef int publish(self) noexcept nogil
    cpdef int fmu_step(self, double t, double h) noexcept nogil
