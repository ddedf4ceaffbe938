/* Haar one-level 2-D DWT and its inverse on contiguous planes: the eager fast path of freqattn.

   Forward: x (P, 2 h2, 2 w2) -> y (P, 4, h2, w2) with the bands (cA, cH, cV, cD) of pywt.dwt2(x,
   "haar"); inverse: y -> x. One pass over memory each way, rows of 2x2 blocks split over threads.
   Built on first use by freqattn/_native.py (plain C, no Python or torch headers) and called
   through ctypes; see that module for when it is used. */
#include <pthread.h>
#include <stdint.h>

#if defined(__GNUC__) && !defined(__clang__) && defined(__x86_64__)
#define CLONES __attribute__((target_clones("arch=x86-64-v4", "arch=x86-64-v3", "default")))
#else
#define CLONES
#endif

#define KERNELS(T, S)                                                                              \
CLONES static void fwd_##S(const T *restrict x, T *restrict y, int64_t r0, int64_t r1, int64_t h2, \
                           int64_t w2) {                                                           \
    const int64_t w = 2 * w2, n2 = h2 * w2;                                                        \
    for (int64_t r = r0; r < r1; ++r) {                                                            \
        const int64_t p = r / h2, i = r % h2;                                                      \
        const T *restrict a0 = x + (p * 2 * h2 + 2 * i) * w, *restrict a1 = a0 + w;                \
        T *restrict ll = y + p * 4 * n2 + i * w2, *restrict lh = ll + n2, *restrict hl = lh + n2,  \
                    *restrict hh = hl + n2;                                                        \
        for (int64_t j = 0; j < w2; ++j) {                                                         \
            const T a = a0[2 * j] * (T)0.5, b = a0[2 * j + 1] * (T)0.5;                            \
            const T c = a1[2 * j] * (T)0.5, d = a1[2 * j + 1] * (T)0.5;                            \
            const T s1 = a + b, d1 = a - b, s2 = c + d, d2 = c - d;                                \
            ll[j] = s1 + s2; lh[j] = s1 - s2; hl[j] = d1 + d2; hh[j] = d1 - d2;                    \
        }                                                                                          \
    }                                                                                              \
}                                                                                                  \
CLONES static void inv_##S(const T *restrict y, T *restrict x, int64_t r0, int64_t r1, int64_t h2, \
                           int64_t w2) {                                                           \
    const int64_t w = 2 * w2, n2 = h2 * w2;                                                        \
    for (int64_t r = r0; r < r1; ++r) {                                                            \
        const int64_t p = r / h2, i = r % h2;                                                      \
        T *restrict a0 = x + (p * 2 * h2 + 2 * i) * w, *restrict a1 = a0 + w;                      \
        const T *restrict ll = y + p * 4 * n2 + i * w2, *restrict lh = ll + n2,                    \
                          *restrict hl = lh + n2, *restrict hh = hl + n2;                          \
        for (int64_t j = 0; j < w2; ++j) {                                                         \
            const T s1 = (ll[j] + lh[j]) * (T)0.5, s2 = (ll[j] - lh[j]) * (T)0.5;                  \
            const T d1 = (hl[j] + hh[j]) * (T)0.5, d2 = (hl[j] - hh[j]) * (T)0.5;                  \
            a0[2 * j] = s1 + d1; a0[2 * j + 1] = s1 - d1; a1[2 * j] = s2 + d2; a1[2 * j + 1] = s2 - d2; \
        }                                                                                          \
    }                                                                                              \
}

KERNELS(float, f32)
KERNELS(double, f64)

typedef void (*kernel_fn)(const void *, void *, int64_t, int64_t, int64_t, int64_t);
typedef struct { kernel_fn fn; const void *src; void *dst; int64_t r0, r1, h2, w2; } job_t;

static void *run_job(void *arg) {
    job_t *j = (job_t *)arg;
    j->fn(j->src, j->dst, j->r0, j->r1, j->h2, j->w2);
    return 0;
}

/* The rows of 2x2 blocks (planes * h2 of them), split evenly over up to 64 threads. */
static int run(kernel_fn fn, const void *src, void *dst, int64_t planes, int64_t h2, int64_t w2, int threads) {
    const int64_t rows = planes * h2;
    if (threads > 64) threads = 64;
    if (threads > rows) threads = (int)rows;
    if (threads < 1) threads = 1;
    job_t jobs[64];
    pthread_t tids[64];
    for (int t = 0; t < threads; ++t) {
        jobs[t] = (job_t){fn, src, dst, rows * t / threads, rows * (t + 1) / threads, h2, w2};
    }
    int started = 0;
    for (int t = 1; t < threads; ++t) {
        if (pthread_create(&tids[t], 0, run_job, &jobs[t]) != 0) break;
        started = t;
    }
    run_job(&jobs[0]);
    for (int t = 1; t <= started; ++t) pthread_join(tids[t], 0);
    for (int t = started + 1; t < threads; ++t) run_job(&jobs[t]); /* jobs whose thread did not start */
    return 0;
}

int freqattn_haar_dwt2_f32(const float *x, float *y, int64_t planes, int64_t h2, int64_t w2, int threads) {
    return run((kernel_fn)fwd_f32, x, y, planes, h2, w2, threads);
}
int freqattn_haar_dwt2_f64(const double *x, double *y, int64_t planes, int64_t h2, int64_t w2, int threads) {
    return run((kernel_fn)fwd_f64, x, y, planes, h2, w2, threads);
}
int freqattn_haar_idwt2_f32(const float *y, float *x, int64_t planes, int64_t h2, int64_t w2, int threads) {
    return run((kernel_fn)inv_f32, y, x, planes, h2, w2, threads);
}
int freqattn_haar_idwt2_f64(const double *y, double *x, int64_t planes, int64_t h2, int64_t w2, int threads) {
    return run((kernel_fn)inv_f64, y, x, planes, h2, w2, threads);
}
