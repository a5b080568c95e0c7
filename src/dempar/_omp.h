/* What Cython cannot say: OpenMP critical sections, atomics, barriers, and the
 * compiler's CPU-feature builtins (they take only a string literal).
 *
 * Orphaned directives (outside the lexical parallel region) bind to the
 * innermost enclosing region, so these static inline functions may be called
 * from inside Cython `parallel()` blocks.  Without OpenMP (DEMPAR_ALLOW_SERIAL
 * builds) they compile to plain updates and the runtime queries report one
 * thread.
 */
#ifndef DEMPAR_OMP_H
#define DEMPAR_OMP_H

#ifdef _OPENMP
#include <omp.h>
#define DP_PRAGMA(x) _Pragma(#x)
#else
#define DP_PRAGMA(x)
static inline int omp_get_thread_num(void) { return 0; }
static inline int omp_get_num_threads(void) { return 1; }
static inline int omp_get_max_threads(void) { return 1; }
static inline double omp_get_wtime(void) { return 0.0; }
#endif

static inline int dp_openmp_enabled(void) {
#ifdef _OPENMP
    return 1;
#else
    return 0;
#endif
}

static inline int dp_openmp_version(void) {
#ifdef _OPENMP
    return _OPENMP;
#else
    return 0;
#endif
}

/* Whether this CPU and its OS run AVX2 code (picks the kernels' AVX2 build). */
static inline int dp_cpu_has_avx2(void) {
#if (defined(__GNUC__) || defined(__clang__)) && (defined(__x86_64__) || defined(__i386__))
    __builtin_cpu_init();
    return __builtin_cpu_supports("avx2") != 0;
#else
    return 0;
#endif
}

/* Whether this translation unit was compiled for AVX2 (-mavx2 or -march=native). */
static inline int dp_built_for_avx2(void) {
#ifdef __AVX2__
    return 1;
#else
    return 0;
#endif
}

/* a[0:3] += (x, y, z) inside the one unnamed critical section */
static inline void dp_critical_add3(double *a, double x, double y, double z) {
    DP_PRAGMA(omp critical)
    {
        a[0] += x; a[1] += y; a[2] += z;
    }
}

/* a += v, b -= v as one critical section: "one lock per pair" */
static inline void dp_critical_pair3(double *a, double *b, double x, double y, double z) {
    DP_PRAGMA(omp critical)
    {
        a[0] += x; a[1] += y; a[2] += z;
        b[0] -= x; b[1] -= y; b[2] -= z;
    }
}

static inline void dp_atomic_add3(double *a, double x, double y, double z) {
    DP_PRAGMA(omp atomic)
    a[0] += x;
    DP_PRAGMA(omp atomic)
    a[1] += y;
    DP_PRAGMA(omp atomic)
    a[2] += z;
}

/* the old value of *p, incremented atomically: a shared work counter */
static inline int dp_fetch_inc(int *p) {
    int v;
    DP_PRAGMA(omp atomic capture)
    v = (*p)++;
    return v;
}

static inline void dp_barrier(void) {
    DP_PRAGMA(omp barrier)
}

/* record an error: of several, the smallest (code, a, b), whichever thread found
   which first (so a report is the same on any team); an out-of-memory or list-size
   error (codes 4, 5), after which the lists are unusable, is never replaced.  The
   named critical keeps the report of one thread whole */
static inline void dp_set_error(int *err, int *ea, int *eb, double *ev,
                                int code, int a, int b, double v) {
    DP_PRAGMA(omp critical(dempar_error))
    {
        int fatal = *err == 4 || *err == 5;
        if (*err == 0 || (!fatal && (code < *err || (code == *err && (a < *ea
                                     || (a == *ea && b < *eb)))))) {
            *err = code; *ea = a; *eb = b; *ev = v;
        }
    }
}

#include <time.h>
/* monotonic wall clock in seconds, usable with or without OpenMP */
static inline double dp_now(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
}

#endif
