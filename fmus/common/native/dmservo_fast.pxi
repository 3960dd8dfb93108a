# The C entry of dmservo_fast.h for the compiled modules: included by the .pxd of each module that
# fills it (fmus/common/values.pxd) or steps on it (the FMUs' model modules). Declarations only.
from libc.stdint cimport int32_t, int64_t
from cpython.pycapsule cimport PyCapsule_New, PyCapsule_GetPointer

cdef extern from "dmservo_fast.h":
    const char *DMSERVO_FAST_CAPSULE
    int DMSERVO_FAST_VERSION
    int DMSERVO_KIND_NONE, DMSERVO_KIND_REAL, DMSERVO_KIND_INTEGER, DMSERVO_KIND_BOOLEAN
    int DMSERVO_DECLINED
    ctypedef int (*dmservo_step_fn)(void *model, double t, double h) noexcept nogil
    ctypedef struct dmservo_fast:
        int32_t version
        int32_t n
        unsigned char *kind
        double *real
        int64_t *integer
        double *lo
        double *hi
        void *model
        dmservo_step_fn do_step
