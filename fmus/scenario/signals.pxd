# The C types of signals.py, for its ahead-of-time compilation by Cython in pure-Python mode (as
# kernel.pxd for the plant's kernel; dmservo/build/aot.py runs the build). No arithmetic here; the FMU's
# step runs without the GIL (noexcept nogil).
cimport cython
from libc cimport math
from libc.stdlib cimport calloc, free
include "dmservo_fast.pxi"

cdef double TIME_TOL, _INF
cdef long STEP, SINES
cdef int OK, ERR_OUTPUT_NOT_FINITE


cdef inline double *_new_doubles(Py_ssize_t n) except NULL:
    cdef double *p = <double *>calloc(n if n > 0 else 1, sizeof(double))
    if p == NULL:
        raise MemoryError()
    return p


cdef inline void _free(void *p) noexcept:
    free(p)


cdef double *floats(Py_ssize_t n) except NULL
cpdef bint reached(double t, double t_event) noexcept nogil
cdef int _signals_step(void *model, double t, double h) noexcept nogil


@cython.final
cdef class Signals:
    cdef public long kind
    cdef public double theta_0, step_amplitude, step_time, step_rate, level, disturbance_time
    cdef Py_ssize_t n_sines
    cdef double *amplitude
    cdef double *omega
    cdef double *phase
    cdef double *V
    cdef Py_ssize_t vr_theta_ref, vr_T_d
    @cython.locals(travel=double, value=double)
    cpdef double reference(self, double t) noexcept nogil
    cpdef double disturbance(self, double t) noexcept nogil
    @cython.locals(r=double, d=double)
    cpdef int publish(self, double t) noexcept nogil
    cpdef int fmu_step(self, double t, double h) noexcept nogil
