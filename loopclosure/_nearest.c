/* The distance from a frame's global descriptor to each location's nearest image.

numpy makes it in six passes over every mapped image (the products, the distances, the minimum
of each run of consecutive images in one location, then of each location's runs); at 50,000
images of 128 float32 dimensions those are 26 MB read and written several times a frame. Here
each image's row is read once and only each run's minimum kept (nearest_loop). For Euclidean
distances on a CPU with half-precision conversions (x86-64 with F16C), a half-precision copy of
the rows bounds each distance first and only the images that may be their run's nearest are
computed exactly (two_stage_loop): half the bytes read, to the same floats.

The products are summed as numpy's einsum sums them on x86-64 (four lanes, sixteen floats a
step with the last four first, no fused multiply-add, the lanes added pairwise), and every
other operation is the float32 one numpy makes, so the distances are the same to the bit there
(tests/test_nearest.py checks them against that order everywhere, and against numpy itself).
The setup compiles this file with -ffp-contract=off so that no compiler fuses them.

Built by setuptools as an optional extension; loopclosure.locations uses numpy where it is not. */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <stdint.h>

#include "_buffers.h"

enum { EUCLIDEAN = 0, COSINE = 1 };

#if defined(__SSE2__)
#include <emmintrin.h>
#define ROWS 4  /* rows at a time: each row's sum is a chain of dependent additions, so four interleave */

static inline float lanes_sum(__m128 v) {
    float x[4];
    _mm_storeu_ps(x, v);
    return (x[0] + x[1]) + (x[2] + x[3]);
}

/* the dot products of rows a .. a + 3 (d floats apart) with b, each in einsum's order; d % 4 == 0 */
static inline void dot_four(const float *a, const float *b, Py_ssize_t d, float *out) {
    __m128 acc[ROWS];
    for (int r = 0; r < ROWS; r++)
        acc[r] = _mm_setzero_ps();
    Py_ssize_t k = 0;
    for (; k + 16 <= d; k += 16)
        for (int step = 12; step >= 0; step -= 4) {
            __m128 y = _mm_loadu_ps(b + k + step);
            for (int r = 0; r < ROWS; r++)
                acc[r] = _mm_add_ps(_mm_mul_ps(_mm_loadu_ps(a + r * d + k + step), y), acc[r]);
        }
    for (; k + 4 <= d; k += 4) {
        __m128 y = _mm_loadu_ps(b + k);
        for (int r = 0; r < ROWS; r++)
            acc[r] = _mm_add_ps(_mm_mul_ps(_mm_loadu_ps(a + r * d + k), y), acc[r]);
    }
    for (int r = 0; r < ROWS; r++)
        out[r] = lanes_sum(acc[r]);
}

/* the dot product of a and b (d floats) in einsum's order: four lanes, sixteen floats a step with
   the last four first, then four at a time, then the rest with the lanes past the end at zero */
static inline float dot(const float *a, const float *b, Py_ssize_t d) {
    __m128 acc = _mm_setzero_ps();
    Py_ssize_t k = 0;
    for (; k + 16 <= d; k += 16)
        for (int step = 12; step >= 0; step -= 4)
            acc = _mm_add_ps(_mm_mul_ps(_mm_loadu_ps(a + k + step), _mm_loadu_ps(b + k + step)), acc);
    for (; k + 4 <= d; k += 4)
        acc = _mm_add_ps(_mm_mul_ps(_mm_loadu_ps(a + k), _mm_loadu_ps(b + k)), acc);
    if (k < d) {
        float x[4] = {0.0f, 0.0f, 0.0f, 0.0f}, y[4] = {0.0f, 0.0f, 0.0f, 0.0f};
        memcpy(x, a + k, sizeof(float) * (size_t)(d - k));
        memcpy(y, b + k, sizeof(float) * (size_t)(d - k));
        acc = _mm_add_ps(_mm_mul_ps(_mm_loadu_ps(x), _mm_loadu_ps(y)), acc);
    }
    return lanes_sum(acc);
}
#else
#define ROWS 1
/* the dot product of a and b (d floats) in einsum's order, one lane at a time */
static inline float dot(const float *a, const float *b, Py_ssize_t d) {
    float acc[4] = {0.0f, 0.0f, 0.0f, 0.0f};
    Py_ssize_t k = 0;
    for (; k + 16 <= d; k += 16) {
        for (int step = 12; step >= 0; step -= 4)
            for (int l = 0; l < 4; l++)
                acc[l] = a[k + step + l] * b[k + step + l] + acc[l];
    }
    for (; k + 4 <= d; k += 4)
        for (int l = 0; l < 4; l++)
            acc[l] = a[k + l] * b[k + l] + acc[l];
    if (k < d)  /* the tail, as einsum loads it: its lanes past the end add zero */
        for (int l = 0; l < 4; l++)
            acc[l] = (k + l < d ? a[k + l] * b[k + l] : 0.0f) + acc[l];
    return (acc[0] + acc[1]) + (acc[2] + acc[3]);
}

#endif

#if defined(__GNUC__) && defined(__x86_64__)
/* --- the first stage: each image's distance from a half-precision copy of its row --------------- */
#include <immintrin.h>
#define HALF_STAGE 1
#define HALF_ROWS 4

__attribute__((target("avx2,fma,f16c")))
static inline float sum8(__m256 v) {
    __m128 s = _mm_add_ps(_mm256_castps256_ps128(v), _mm256_extractf128_ps(v, 1));
    s = _mm_add_ps(s, _mm_movehl_ps(s, s));
    return _mm_cvtss_f32(_mm_add_ss(s, _mm_shuffle_ps(s, s, 1)));
}

/* out[i] = the distance from q to half-precision row i, for i in [0, n) */
__attribute__((target("avx2,fma,f16c")))
static void half_distances(const uint16_t *half, Py_ssize_t d, const float *q, Py_ssize_t n, float *out) {
    Py_ssize_t wide = d - d % 8;
    for (Py_ssize_t i = 0; i < n; i += HALF_ROWS) {  /* four rows at once: their sums do not wait on each other */
        int rows = n - i < HALF_ROWS ? (int)(n - i) : HALF_ROWS;
        __m256 acc[HALF_ROWS];
        for (int r = 0; r < HALF_ROWS; r++)
            acc[r] = _mm256_setzero_ps();
        for (Py_ssize_t k = 0; k < wide; k += 8) {
            __m256 y = _mm256_loadu_ps(q + k);
            for (int r = 0; r < rows; r++) {
                __m256 x = _mm256_cvtph_ps(_mm_loadu_si128((const __m128i *)(half + (i + r) * d + k)));
                __m256 diff = _mm256_sub_ps(x, y);
                acc[r] = _mm256_fmadd_ps(diff, diff, acc[r]);
            }
        }
        for (int r = 0; r < rows; r++) {
            float t = sum8(acc[r]);
            for (Py_ssize_t k = wide; k < d; k++) {
                float diff = _cvtsh_ss(half[(i + r) * d + k]) - q[k];
                t += diff * diff;
            }
            out[i + r] = sqrtf(t);
        }
    }
}

static int half_stage_runs(void) {
    return __builtin_cpu_supports("avx2") && __builtin_cpu_supports("fma") && __builtin_cpu_supports("f16c");
}
#else
#define HALF_STAGE 0
#endif

static inline float distance_of(float p, float sq, float qq, float qnorm, int metric) {
    if (metric == EUCLIDEAN) {
        float t = (sq - 2.0f * p) + qq;
        return t > 0.0f ? t : 0.0f;
    }
    float norms = sqrtf(sq) * qnorm;  /* 1 - cos; a zero row or query is at 1 */
    return 1.0f - (norms > 0.0f ? p / norms : 0.0f);
}

/* where run r's images end among the first n (the runs that begin among them are those before
   the first start at n or later) */
static inline Py_ssize_t run_end(const int64_t *starts, Py_ssize_t runs, Py_ssize_t r, Py_ssize_t n) {
    return r + 1 < runs && starts[r + 1] < n ? starts[r + 1] : n;
}

/* each image's distance in turn (four rows at once where they are whole SSE vectors: each row's
   sum is a chain of dependent additions, so four interleave) into near (n floats of scratch), then
   each run's images [starts[r], min(starts[r + 1], n)): the least of them lowers its location's
   entry of out (float64, one per location, filled with inf) */
static void nearest_loop(const float *rows, Py_ssize_t d, const float *sq, const float *q, float qq, float qnorm,
                         int metric, const int64_t *starts, const int64_t *run_location, Py_ssize_t runs,
                         Py_ssize_t n, float *near, double *out) {
    Py_ssize_t i = 0;
#if ROWS > 1
    if (d % 4 == 0)
        for (float p[ROWS]; i + ROWS <= n; i += ROWS) {
            dot_four(rows + i * d, q, d, p);
            for (int j = 0; j < ROWS; j++)
                near[i + j] = distance_of(p[j], sq[i + j], qq, qnorm, metric);
        }
#endif
    for (; i < n; i++)
        near[i] = distance_of(dot(rows + i * d, q, d), sq[i], qq, qnorm, metric);
    for (Py_ssize_t r = 0; r < runs && starts[r] < n; r++) {
        Py_ssize_t hi = run_end(starts, runs, r, n);
        float best = INFINITY;
        for (Py_ssize_t j = starts[r]; j < hi; j++)
            best = near[j] < best ? near[j] : best;
        /* the square root after the minimum: it keeps their order, so it is the same float */
        double dist = metric == EUCLIDEAN ? (double)sqrtf(best) : (double)best;
        if (dist < out[run_location[r]])
            out[run_location[r]] = dist;
    }
}

#if HALF_STAGE
/* the bounds on the float numpy computes for the squared distance to row i, from the distance
   near to its half-precision copy (see two_stage_loop) */
static inline void bounds(double near, double slack, double sq, double qq2, double spread, double rounding,
                          double *lo, double *up) {
    if (!isfinite(near) || !isfinite(slack) || !isfinite(sq)) {
        *lo = -INFINITY;
        *up = INFINITY;
        return;
    }
    double t_lo = near * (1.0 - spread) - slack, t_hi = near * (1.0 + spread) + slack;
    double err = rounding * (sq + qq2);
    t_lo = t_lo > 0.0 ? t_lo : 0.0;
    *lo = t_lo * t_lo - err;
    *up = t_hi * t_hi + err;
}

/* nearest_loop for Euclidean distances in two stages. A half-precision copy of row i lies within
   slack[i] of it, so the distance to the copy bounds the distance to the row, and with the float32
   rounding of numpy's formula (at most about (d + 3) u (|x| + |q|)^2 on its square, taken twice
   over) it bounds the float numpy computes. Within each run only the images whose lower bound is
   at most the least upper bound can hold its minimum: those alone are computed exactly, as
   nearest_loop does (on a drive's map about one per run). Their rows are fetched ahead, since
   they are scattered over the map. The rows read are half the bytes, and the result is the same
   float. near and chosen: n floats and indices of scratch, ends: runs. */
static void two_stage_loop(const float *rows, const uint16_t *half, const float *slack, Py_ssize_t d,
                           const float *sq, const float *q, float qq, const int64_t *starts,
                           const int64_t *run_location, Py_ssize_t runs, Py_ssize_t n, float *near,
                           int64_t *chosen, int64_t *ends, double *out) {
    /* spread: the float32 sum's relative error on near, twice over; rounding: numpy's formula's
       (d + 4) u (|x| + |q|)^2, twice over, and twice again for (|x| + |q|)^2 <= 2 (|x|^2 + |q|^2) */
    const double u = 1.0 / 16777216.0, spread = (2.0 * (double)d + 8.0) * u;
    const double rounding = 2.0 * 2.0 * ((double)d + 4.0) * u;
    double qq2 = 0.0;
    for (Py_ssize_t k = 0; k < d; k++)
        qq2 += (double)q[k] * (double)q[k];
    half_distances(half, d, q, n, near);
    Py_ssize_t total = 0, used = 0;  /* the chosen images, run after run; ends[r]: where run r's choices end */
    for (Py_ssize_t r = 0; r < runs && starts[r] < n; r++, used++) {
        Py_ssize_t hi = run_end(starts, runs, r, n);
        double bound = INFINITY, lo, up;
        for (Py_ssize_t j = starts[r]; j < hi; j++) {
            bounds(near[j], slack[j], sq[j], qq2, spread, rounding, &lo, &up);
            bound = up < bound ? up : bound;
        }
        for (Py_ssize_t j = starts[r]; j < hi; j++) {
            bounds(near[j], slack[j], sq[j], qq2, spread, rounding, &lo, &up);
            if (lo <= bound)
                chosen[total++] = j;
        }
        ends[r] = total;
    }
    const Py_ssize_t line = 64 / sizeof(float), ahead = 8;
    for (Py_ssize_t r = 0, c = 0; r < used; r++) {
        float best = INFINITY;
        for (; c < ends[r]; c++) {
            if (c + ahead < total)  /* a row chosen a few images on: the chosen rows lie scattered over the map */
                for (Py_ssize_t k = 0; k < d; k += line)
                    __builtin_prefetch(rows + chosen[c + ahead] * d + k);
            float t = distance_of(dot(rows + chosen[c] * d, q, d), sq[chosen[c]], qq, 0.0f, EUCLIDEAN);
            best = t < best ? t : best;
        }
        double dist = (double)sqrtf(best);
        if (dist < out[run_location[r]])
            out[run_location[r]] = dist;
    }
}
#endif

static PyObject *nearest_per_run(PyObject *self, PyObject *args) {
    PyObject *orows, *ohalf, *oslack, *osq, *oq, *ostarts, *olocation, *oout;
    Py_ssize_t capacity, d, n, runs, locations;
    float qq, qnorm;
    int metric;
    if (!PyArg_ParseTuple(args, "OOOnnOOffiOOnnOn", &orows, &ohalf, &oslack, &capacity, &d, &osq, &oq, &qq, &qnorm,
                          &metric, &ostarts, &olocation, &runs, &n, &oout, &locations))
        return NULL;
    if ((ohalf == Py_None) != (oslack == Py_None)) {
        PyErr_SetString(PyExc_ValueError, "the half-precision rows need their slack, and the slack its rows");
        return NULL;
    }
    if (d < 1 || n < 0 || n > capacity || runs < 0 || (metric != EUCLIDEAN && metric != COSINE)) {
        PyErr_SetString(PyExc_ValueError, "the rows, their dimension and the metric must be valid");
        return NULL;
    }
    Want wants[] = {{orows, 0, "rows", 4, capacity * d}, {osq, 0, "squared norms", 4, capacity},
                    {oq, 0, "query", 4, d}, {ostarts, 0, "run starts", 8, runs},
                    {olocation, 0, "run locations", 8, runs}, {oout, 1, "distances", 8, locations},
                    {ohalf, 0, "half-precision rows", 2, capacity * d}, {oslack, 0, "slack", 4, capacity}};
    Py_buffer v[8];
    if (take_all(wants, v, 8) < 0)
        return NULL;
    /* every run is checked before the loop trusts it: ascending from 0, each location in range */
    const int64_t *starts = v[3].buf, *run_location = v[4].buf;
    for (Py_ssize_t r = 0; r < runs; r++) {
        if (starts[r] < 0 || (r == 0 ? starts[r] != 0 : starts[r] <= starts[r - 1]) || run_location[r] < 0 ||
            run_location[r] >= locations) {
            PyErr_SetString(PyExc_ValueError, "the runs must start at 0, ascend, and name locations in range");
            release_all(v, 8);
            return NULL;
        }
    }
    int two_stage = 0;
#if HALF_STAGE
    two_stage = ohalf != Py_None && metric == EUCLIDEAN && half_stage_runs();
#endif
    float *near = NULL;
    int64_t *chosen = NULL, *ends = NULL;
    if (!(near = PyMem_RawMalloc(sizeof(float) * (n > 0 ? n : 1))) ||
        (two_stage && (!(chosen = PyMem_RawMalloc(sizeof(int64_t) * (n > 0 ? n : 1))) ||
                       !(ends = PyMem_RawMalloc(sizeof(int64_t) * (runs > 0 ? runs : 1)))))) {
        PyMem_RawFree(near);
        PyMem_RawFree(chosen);
        release_all(v, 8);
        return PyErr_NoMemory();
    }
    Py_BEGIN_ALLOW_THREADS
#if HALF_STAGE
    if (two_stage)
        two_stage_loop(v[0].buf, v[6].buf, v[7].buf, d, v[1].buf, v[2].buf, qq, starts, run_location, runs, n,
                       near, chosen, ends, v[5].buf);
#endif
    if (!two_stage)
        nearest_loop(v[0].buf, d, v[1].buf, v[2].buf, qq, qnorm, metric, starts, run_location, runs, n, near,
                     v[5].buf);
    Py_END_ALLOW_THREADS
    PyMem_RawFree(near);
    PyMem_RawFree(chosen);
    PyMem_RawFree(ends);
    release_all(v, 8);
    return PyBool_FromLong(two_stage);
}

static PyObject *two_stage(PyObject *self, PyObject *noargs) {
#if HALF_STAGE
    return PyBool_FromLong(half_stage_runs());
#else
    Py_RETURN_FALSE;
#endif
}

static PyMethodDef methods[] = {
    {"nearest_per_run", nearest_per_run, METH_VARARGS,
     "nearest_per_run(rows, half, slack, capacity, d, sq, q, qq, qnorm, metric, starts, run_location, runs, n, out, locations): "
     "lower each location's entry of out to the distance from q to its nearest image among the first n; "
     "True where the half-precision rows bounded it first."},
    {"two_stage", two_stage, METH_NOARGS, "two_stage(): whether this CPU bounds distances by half-precision rows."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "_nearest", NULL, -1, methods};

PyMODINIT_FUNC PyInit__nearest(void) { return PyModule_Create(&module); }
