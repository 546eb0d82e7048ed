/* The C library's own sin, cos, exp, log, expm1 and pow over an array of doubles (and CPython's
 * random.gauss arithmetic from the draws: vl_gauss_pairs), for the batch engine
 * (fmus/common/vector_libm.py loads this through ctypes).  Each loop calls the same libm function that
 * Python's math module calls, one element at a time, so the results are the C library's bit for bit
 * (numpy's own SIMD kernels may differ in the last bit).  Compiled without fast-math, with
 * -ffp-contract=off -fno-builtin -fno-tree-vectorize, so that the compiler neither folds nor
 * contracts anything nor swaps in a vector variant (libmvec) of these functions. */
#include <math.h>
#include <stddef.h>

#define VL_EXPORT __attribute__((visibility("default")))

#define VL_UNARY(name, fn)                                                         \
    VL_EXPORT void name(const double *x, double *out, size_t n) {                   \
        for (size_t i = 0; i < n; i++) out[i] = fn(x[i]);                           \
    }

VL_UNARY(vl_sin, sin)
VL_UNARY(vl_cos, cos)
VL_UNARY(vl_exp, exp)
VL_UNARY(vl_log, log)
VL_UNARY(vl_expm1, expm1)

/* pow(x[i], y[i]) */
VL_EXPORT void vl_pow(const double *x, const double *y, double *out, size_t n) {
    for (size_t i = 0; i < n; i++) out[i] = pow(x[i], y[i]);
}

/* pow(x[i], y) */
VL_EXPORT void vl_pow_scalar(const double *x, double y, double *out, size_t n) {
    for (size_t i = 0; i < n; i++) out[i] = pow(x[i], y);
}

/* pow(x, y[i]) */
VL_EXPORT void vl_scalar_pow(double x, const double *y, double *out, size_t n) {
    for (size_t i = 0; i < n; i++) out[i] = pow(x, y[i]);
}

/* CPython's random.Random.gauss (Lib/random.py) for n generators that hold no normal, from their two
 * draws u1[i], u2[i] (random(), in that order): x2pi = u1 * twopi, g2rad = sqrt(-2.0 * log(1.0 - u2)),
 * z[i] = cos(x2pi) * g2rad (the normal returned), next[i] = sin(x2pi) * g2rad (its gauss_next); the
 * same IEEE operations and libm calls in the same order as the Python code
 * (orchestrator/batch_stack.py StackedRandom). */
VL_EXPORT void vl_gauss_pairs(const double *u1, const double *u2, double twopi, double *z, double *next,
                              size_t n) {
    for (size_t i = 0; i < n; i++) {
        double x2pi = u1[i] * twopi;
        double g2rad = sqrt(-2.0 * log(1.0 - u2[i]));
        z[i] = cos(x2pi) * g2rad;
        next[i] = sin(x2pi) * g2rad;
    }
}

/* the version of this interface (the loader checks it) */
VL_EXPORT int vl_version(void) { return 2; }
