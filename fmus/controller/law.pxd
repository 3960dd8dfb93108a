# The C types of law.py, for its ahead-of-time compilation by Cython in pure-Python mode (as
# kernel.pxd for the plant's kernel; dmservo/build/aot.py runs the build and documents the directives).
# This file holds no arithmetic. The hot path, AcacLaw.sample with Rls.update and Sampler.fmu_step,
# runs without the GIL (noexcept nogil): a non-finite value is what the FMU's step checks for.
cimport cython
from libc cimport math
from libc.stdint cimport int64_t
from libc.stdlib cimport calloc, free
include "dmservo_fast.pxi"

cdef double L1, L2, _INF, TIME_RTOL, STEP_RTOL
cdef Py_ssize_t N_THETA, F1, F2, G0, G1
cdef int64_t RLS_GUARD_NONE, RLS_GUARD_EXCITATION, RLS_GUARD_TRACE, POSITION_DEN_MAX
cdef int OK, ERR_STEP_SIZE, ERR_OFF_GRID, ERR_CROSSES_SAMPLE, ERR_U_NOT_FINITE, ERR_OUTPUT_NOT_FINITE, ERR_POSITION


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
cdef int64_t *_new_int64s_or_list(Py_ssize_t n) except NULL
cdef int64_t gcd(int64_t a, int64_t b) noexcept nogil
cdef int _sampler_step(void *model, double t, double h) noexcept nogil


@cython.final
cdef class Rls:
    cdef double *_theta
    cdef double *_P
    cdef double *_P0
    cdef double *_box
    cdef double *_w
    cdef double *_newP
    cdef public int64_t n_updates, n_resets, n_trace_limits, n_unexcited
    cdef public double last_error
    cpdef double estimate(self, Py_ssize_t i) except? -1.0
    @cython.locals(v=double, lo=double, hi=double, lim=double, g1=double)
    cpdef void project(self, double eta, double pole_max) noexcept nogil
    @cython.locals(p0=double, p1=double, p2=double, p3=double, dy=double, du=double, d=double, eps=double,
                   g=double, inv_lam=double, trace=double, v=double, s=double)
    cdef void update(self, const double *phi, double y, double lam, double trace_max=*, double eta=*,
                     double pole_max=*, double dy_min=*, double du_min=*) noexcept nogil


@cython.final
cdef class AcacLaw:
    cdef double *_phi
    cdef object _p
    cdef public Rls rls
    cdef public int64_t k
    cdef public double y1, y2, u1, u2, e1, ugs1, ui1, r1
    cdef public double e, u_gs, u_i, u_f, v, u
    cdef public bint saturated
    cdef public double eta, k_i_plus, k_i_minus, c_i, k_f, lambda_rls, u_max, excitation_dy, excitation_du
    cdef public double P_trace_max, gs_pole_max
    cdef public bint feedforward, ui_reset, ui_literal, gs_literal
    cdef public int64_t rls_guard
    @cython.locals(r=double, y=double, f1=double, f2=double, g0=double, g1=double, e=double, dr=double, de=double,
                   u_gs=double, held=double, u_i=double, increment=double, k_i=double, u_f=double, v=double,
                   u_max=double, cap=double, u=double, ugs_fed=double, guard=int64_t)
    cpdef double sample(self, double theta_ref, double theta_m) noexcept nogil


@cython.final
cdef class Sampler:
    cdef public AcacLaw law
    cdef public double Ts, start_time, fit_Ts, fit_h
    cdef public int64_t num, den, fit_n
    cdef double *V
    cdef int64_t *VI
    cdef int64_t *vr_out
    cdef Py_ssize_t vr_theta_ref, vr_theta_m
    @cython.locals(ratio=double, f=int64_t, d=double, n=int64_t)
    cpdef int64_t substeps(self, double h) noexcept nogil
    cpdef double expected_time(self, int64_t n_samples) noexcept nogil
    @cython.locals(n_samples=int64_t, num=int64_t, den=int64_t, n=int64_t, expected=double, new_num=int64_t,
                   new_den=int64_t, g=int64_t, u=double)
    cpdef int fmu_step(self, double t, double h) noexcept nogil
