# The C types of values.py, for its ahead-of-time compilation by Cython in pure-Python mode (as
# kernel.pxd for the plant's kernel: dmservo/build/aot.py). The struct is dmservo_fast.h's.
cimport cython
from libc.stdlib cimport calloc, free
include "dmservo_fast.pxi"


cdef inline dmservo_fast *_new_fast(Py_ssize_t n) except NULL:
    cdef dmservo_fast *f = <dmservo_fast *>calloc(1, sizeof(dmservo_fast))
    if f == NULL:
        raise MemoryError()
    f.version = DMSERVO_FAST_VERSION
    f.n = <int32_t>n
    f.kind = <unsigned char *>calloc(n + 1, sizeof(unsigned char))
    f.real = <double *>calloc(n + 1, sizeof(double))
    f.integer = <int64_t *>calloc(n + 1, sizeof(int64_t))
    f.lo = <double *>calloc(n + 1, sizeof(double))
    f.hi = <double *>calloc(n + 1, sizeof(double))
    if f.kind == NULL or f.real == NULL or f.integer == NULL or f.lo == NULL or f.hi == NULL:
        _free_fast(f)
        raise MemoryError()
    return f


cdef inline void _free_fast(dmservo_fast *f) noexcept:
    if f != NULL:
        free(f.kind)
        free(f.real)
        free(f.integer)
        free(f.lo)
        free(f.hi)
        free(f)


cdef class Values:
    cdef readonly Py_ssize_t n
    cdef dmservo_fast *fast
    cdef unsigned char *kind
    cdef double *real
    cdef int64_t *integer
    cdef double *lo
    cdef double *hi
    cdef readonly object capsule
    cdef public object model
    cdef int _slot(self, Py_ssize_t vr, int kind, str what) except -1
    cpdef double real_value(self, Py_ssize_t vr) except? -1.0
    cpdef int set_real_value(self, Py_ssize_t vr, double value) except -1
    cpdef int64_t integer_value(self, Py_ssize_t vr) except? -1
    cpdef int set_integer_value(self, Py_ssize_t vr, int64_t value) except -1
    cpdef detach(self)
