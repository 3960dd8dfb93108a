/* dmservo_fast.h -- the C entry an FMU's compiled code publishes to the native wrapper.
 *
 * A slave whose models are compiled (fmus/common/values.py and the FMU's model module, compiled
 * ahead of time by dmservo build) offers the attribute _fmi2_fast: an object whose attribute
 * `capsule` is a PyCapsule named DMSERVO_FAST_CAPSULE holding a pointer to this struct. The
 * object owns the struct and every array in it; the wrapper keeps a reference to the object for
 * as long as it uses the pointer (fmi2_python.c). Everything here is plain C: the wrapper reads and
 * writes the values and calls do_step without the GIL.
 *
 * The values are those of the slave's variables, by value reference: the slave's Python
 * attributes of those names read and write the same memory, so Python code (parameters, FMU
 * state, errors) and the compiled step see one set of values.
 */
#ifndef DMSERVO_FAST_H
#define DMSERVO_FAST_H

#include <stdint.h>

#define DMSERVO_FAST_CAPSULE "fmus.common.values.fast"
#define DMSERVO_FAST_VERSION 1

/* what a value reference holds (kind[vr]) */
#define DMSERVO_KIND_NONE 0    /* nothing stored here: the slave's Python methods answer */
#define DMSERVO_KIND_REAL 1    /* real[vr] */
#define DMSERVO_KIND_INTEGER 2 /* integer[vr] */
#define DMSERVO_KIND_BOOLEAN 3 /* integer[vr], 0 or 1 */

/* do_step's answer: 0 done; > 0 failed (the model's code: the slave's Python method
 * _fmi2_fast_error(code, t, h) raises the message, the state is what the failed step left, as in
 * Python); DMSERVO_DECLINED: nothing was changed, the slave's Python do_step takes the call. */
#define DMSERVO_DECLINED (-1)

typedef int (*dmservo_step_fn)(void *model, double t, double h);

typedef struct dmservo_fast {
    int32_t version;   /* DMSERVO_FAST_VERSION */
    int32_t n;         /* value references 0 .. n-1 */
    unsigned char *kind;
    double *real;
    int64_t *integer;
    double *lo, *hi;   /* a Real input v with lo[vr] < v < hi[vr] is stored as is; else NaN: Python */
    void *model;       /* the model the step runs on, or NULL */
    dmservo_step_fn do_step;  /* or NULL: every fmi2DoStep goes to Python */
} dmservo_fast;

#endif
