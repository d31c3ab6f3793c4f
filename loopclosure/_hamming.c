/* Exact Hamming nearest neighbours of binary codes, and the fine-word scores of ImageWords.

Three loops that numpy and faiss make in several passes each, made here in one: the k nearest
codes of each query (the shared words' quantizer), each query's two nearest codes together with
each code's nearest query (the mutual ratio-test matcher, whose backward search then costs
nothing), and the IDF sum of the postings whose 64-bit signatures lie within a Hamming radius
(image_words.ImageWords.scores). Ties go to the lower index, as in faiss's heap search, and the
scores are summed in the order numpy's bincount sums them: the results are the same to the bit.
The GIL is released inside each loop, so another thread describes the next frame meanwhile.

Built by setuptools as an optional extension; loopclosure.hamming falls back to faiss and
image_words to numpy where it is not built. */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <stdint.h>
#include <string.h>

#include "_buffers.h"

#if defined(__GNUC__) && !defined(__clang__) && defined(__x86_64__) && defined(__linux__)
/* one copy with the POPCNT instruction, one without, chosen when the library loads */
#define KERNEL __attribute__((target_clones("popcnt", "default")))
#else
#define KERNEL
#endif

#define FAR INT32_MAX

static inline int distance(const uint8_t *a, const uint8_t *b, Py_ssize_t bytes) {
    int d = 0;
    Py_ssize_t i = 0;
    for (; i + 8 <= bytes; i += 8) {
        uint64_t x, y;
        memcpy(&x, a + i, 8);
        memcpy(&y, b + i, 8);
        d += __builtin_popcountll(x ^ y);
    }
    for (; i < bytes; i++)
        d += __builtin_popcount((unsigned)(a[i] ^ b[i]));
    return d;
}

static inline uint64_t word(const uint8_t *p) {  /* an unaligned load, as one instruction */
    uint64_t w;
    memcpy(&w, p, 8);
    return w;
}

static inline int distance32(const uint8_t *a, const uint8_t *b) {
    return __builtin_popcountll(word(a) ^ word(b)) + __builtin_popcountll(word(a + 8) ^ word(b + 8)) +
           __builtin_popcountll(word(a + 16) ^ word(b + 16)) + __builtin_popcountll(word(a + 24) ^ word(b + 24));
}

/* the two nearest so far (d1 <= d2) with code j at distance d; ties stay with the earlier code */
static inline void keep_two(int d, int64_t j, int *d1, int *d2, int64_t *i1, int64_t *i2) {
    if (d < *d2) {
        if (d < *d1) {
            *d2 = *d1;
            *i2 = *i1;
            *d1 = d;
            *i1 = j;
        } else {
            *d2 = d;
            *i2 = j;
        }
    }
}

/* four queries' two nearest into their rows of the (distances, indices) result */
static inline void store_two(int32_t *dist, int64_t *idx, const int *d1, const int *d2, const int64_t *i1,
                             const int64_t *i2) {
    for (int r = 0; r < 4; r++) {
        dist[2 * r] = d1[r];
        dist[2 * r + 1] = d2[r];
        idx[2 * r] = i1[r];
        idx[2 * r + 1] = i2[r];
    }
}

/* the two nearest codes of queries i .. i + 3 (32 bytes each), and with track each code's nearest
   query so far in (col_dist, col); always inlined, so that the constant track leaves no test per pair */
#if defined(__GNUC__)
#define INLINE static inline __attribute__((always_inline))
#else
#define INLINE static inline
#endif
INLINE void two_nearest_of_four(const uint8_t *q, Py_ssize_t i, const uint8_t *codes, Py_ssize_t n,
                                int32_t *dist, int64_t *idx, int32_t *col_dist, int64_t *col, const int track) {
    const uint8_t *x = q + i * 32;
    int d1[4] = {FAR, FAR, FAR, FAR}, d2[4] = {FAR, FAR, FAR, FAR};
    int64_t i1[4] = {-1, -1, -1, -1}, i2[4] = {-1, -1, -1, -1};
    for (Py_ssize_t j = 0; j < n; j++) {
        const uint8_t *y = codes + j * 32;
        int cd = track ? col_dist[j] : 0;
        int64_t ci = track ? col[j] : 0;
        for (int r = 0; r < 4; r++) {
            int d = distance32(x + 32 * r, y);
            if (track && d < cd) {
                cd = d;
                ci = i + r;
            }
            keep_two(d, j, &d1[r], &d2[r], &i1[r], &i2[r]);
        }
        if (track) {
            col_dist[j] = cd;
            col[j] = ci;
        }
    }
    store_two(dist + 2 * i, idx + 2 * i, d1, d2, i1, i2);
}

/* d into the ascending (dist, idx) list of k: after the entries it does not beat (ties stay first) */
static inline void insert(int32_t *dist, int64_t *idx, Py_ssize_t k, int d, int64_t j) {
    if (d >= dist[k - 1])
        return;
    Py_ssize_t at = k - 1;
    while (at > 0 && d < dist[at - 1]) {
        dist[at] = dist[at - 1];
        idx[at] = idx[at - 1];
        at--;
    }
    dist[at] = d;
    idx[at] = j;
}

KERNEL static void knn_loop(const uint8_t *q, Py_ssize_t nq, const uint8_t *codes, Py_ssize_t n,
                            Py_ssize_t bytes, Py_ssize_t k, int32_t *dist, int64_t *idx) {
    for (Py_ssize_t i = 0; i < nq * k; i++) {
        dist[i] = FAR;
        idx[i] = -1;
    }
    Py_ssize_t i = 0;
    if (bytes == 32 && k == 2)  /* the ratio test's two: kept in registers */
        for (; i + 4 <= nq; i += 4)
            two_nearest_of_four(q, i, codes, n, dist, idx, NULL, NULL, 0);
    if (bytes == 32) {  /* four queries at a time share each code's load; only a closer code is inserted */
        for (; i + 4 <= nq; i += 4) {
            const uint8_t *x = q + i * 32;
            int kth[4] = {FAR, FAR, FAR, FAR};
            for (Py_ssize_t j = 0; j < n; j++) {
                const uint8_t *y = codes + j * 32;
                for (int r = 0; r < 4; r++) {
                    int d = distance32(x + 32 * r, y);
                    if (d < kth[r]) {
                        insert(dist + (i + r) * k, idx + (i + r) * k, k, d, j);
                        kth[r] = dist[(i + r) * k + k - 1];
                    }
                }
            }
        }
    }
    for (; i < nq; i++) {
        const uint8_t *a = q + i * bytes;
        for (Py_ssize_t j = 0; j < n; j++)
            insert(dist + i * k, idx + i * k, k, distance(a, codes + j * bytes, bytes), j);
    }
}

/* each query's two nearest codes, and each code's nearest query (col) */
KERNEL static void mutual_loop(const uint8_t *q, Py_ssize_t nq, const uint8_t *codes, Py_ssize_t n,
                               Py_ssize_t bytes, int32_t *dist, int64_t *idx, int32_t *col_dist,
                               int64_t *col) {
    for (Py_ssize_t j = 0; j < n; j++) {
        col_dist[j] = FAR;
        col[j] = -1;
    }
    for (Py_ssize_t i = 0; i < 2 * nq; i++) {
        dist[i] = FAR;
        idx[i] = -1;
    }
    Py_ssize_t i = 0;
    if (bytes == 32)  /* four queries at a time share each code's load and its column's update */
        for (; i + 4 <= nq; i += 4)
            two_nearest_of_four(q, i, codes, n, dist, idx, col_dist, col, 1);
    for (; i < nq; i++) {
        const uint8_t *a = q + i * bytes;
        for (Py_ssize_t j = 0; j < n; j++) {
            int d = distance(a, codes + j * bytes, bytes);
            if (d < col_dist[j]) {
                col_dist[j] = d;
                col[j] = i;
            }
            insert(dist + 2 * i, idx + 2 * i, 2, d, j);
        }
    }
}

KERNEL static void score_loop(const uint8_t *offsets, int wide, const int64_t *lo, const int64_t *hi,
                              const int64_t *rows, Py_ssize_t nrows, const int64_t *row_word,
                              const double *word_idf, const uint64_t *row_sig, const uint64_t *sig,
                              int radius, int64_t *last_word, double *out, int64_t images, int64_t *bad) {
    for (Py_ssize_t r = 0; r < nrows; r++) {
        int64_t row = rows[r], word = row_word[row];
        double idf = word_idf[word];
        uint64_t s = row_sig ? row_sig[row] : 0;
        for (int64_t p = lo[row]; p < hi[row]; p++) {
            if (sig && __builtin_popcountll(sig[p] ^ s) > radius)
                continue;
            int64_t image = wide ? (int64_t)((const int32_t *)offsets)[p] : (int64_t)((const uint16_t *)offsets)[p];
            if (image < 0 || image >= images) {  /* a posting outside the run: stop, and say which */
                *bad = p;
                return;
            }
            if (last_word[image] == word)  /* an image counts each word once */
                continue;
            last_word[image] = word;
            out[image] += idf;
        }
    }
}

/* --- the Python side: buffers in, results written into the caller's arrays ----------------- */

static PyObject *knn(PyObject *self, PyObject *args) {
    PyObject *oq, *oc, *od, *oi;
    Py_ssize_t nq, n, bytes, k;
    if (!PyArg_ParseTuple(args, "OnOnnnOO", &oq, &nq, &oc, &n, &bytes, &k, &od, &oi))
        return NULL;
    if (k < 1 || bytes < 1 || nq < 0 || n < 0) {
        PyErr_SetString(PyExc_ValueError, "k and the code size must be positive");
        return NULL;
    }
    Want wants[] = {{oq, 0, "queries", bytes, nq}, {oc, 0, "codes", bytes, n},
                    {od, 1, "distances", 4, nq * k}, {oi, 1, "indices", 8, nq * k}};
    Py_buffer v[4];
    if (take_all(wants, v, 4) < 0)
        return NULL;
    Py_BEGIN_ALLOW_THREADS
    knn_loop(v[0].buf, nq, v[1].buf, n, bytes, k, v[2].buf, v[3].buf);
    Py_END_ALLOW_THREADS
    release_all(v, 4);
    Py_RETURN_NONE;
}

static PyObject *mutual(PyObject *self, PyObject *args) {
    PyObject *oq, *oc, *od, *oi, *ocd, *oci;
    Py_ssize_t nq, n, bytes;
    if (!PyArg_ParseTuple(args, "OnOnnOOOO", &oq, &nq, &oc, &n, &bytes, &od, &oi, &ocd, &oci))
        return NULL;
    if (bytes < 1 || nq < 0 || n < 0) {
        PyErr_SetString(PyExc_ValueError, "the code size must be positive");
        return NULL;
    }
    Want wants[] = {{oq, 0, "queries", bytes, nq}, {oc, 0, "codes", bytes, n},
                    {od, 1, "distances", 4, 2 * nq}, {oi, 1, "indices", 8, 2 * nq},
                    {ocd, 1, "code distances", 4, n}, {oci, 1, "code nearest", 8, n}};
    Py_buffer v[6];
    if (take_all(wants, v, 6) < 0)
        return NULL;
    Py_BEGIN_ALLOW_THREADS
    mutual_loop(v[0].buf, nq, v[1].buf, n, bytes, v[2].buf, v[3].buf, v[4].buf, v[5].buf);
    Py_END_ALLOW_THREADS
    release_all(v, 6);
    Py_RETURN_NONE;
}

static PyObject *score_postings(PyObject *self, PyObject *args) {
    PyObject *ooff, *olo, *ohi, *orows, *oword, *oidf, *orsig, *osig, *olast, *oout;
    Py_ssize_t postings, nq, nrows, words, images;
    int wide, radius;
    if (!PyArg_ParseTuple(args, "OinOOnOOnOnOOiOOn", &ooff, &wide, &postings, &olo, &ohi, &nq, &orows, &oword,
                          &words, &oidf, &nrows, &orsig, &osig, &radius, &olast, &oout, &images))
        return NULL;
    if ((orsig == Py_None) != (osig == Py_None)) {
        PyErr_SetString(PyExc_ValueError, "signatures are needed for both the rows and the postings, or neither");
        return NULL;
    }
    Want wants[] = {{ooff, 0, "offsets", wide ? 4 : 2, postings}, {olo, 0, "lo", 8, nq}, {ohi, 0, "hi", 8, nq},
                    {orows, 0, "rows", 8, nrows}, {oword, 0, "row words", 8, nq}, {oidf, 0, "word idf", 8, words},
                    {orsig, 0, "row signatures", 8, nq}, {osig, 0, "signatures", 8, postings},
                    {olast, 1, "last word", 8, images}, {oout, 1, "scores", 8, images}};
    Py_buffer v[10];
    if (take_all(wants, v, 10) < 0)
        return NULL;
    /* every range and index is checked before the loop trusts them */
    const int64_t *lo = v[1].buf, *hi = v[2].buf, *rows = v[3].buf, *row_word = v[4].buf;
    for (Py_ssize_t r = 0; r < nq; r++) {
        if (lo[r] < 0 || hi[r] > postings || lo[r] > hi[r] || row_word[r] < 0 || row_word[r] >= words) {
            PyErr_SetString(PyExc_ValueError, "a posting range or word is out of bounds");
            release_all(v, 10);
            return NULL;
        }
    }
    for (Py_ssize_t r = 0; r < nrows; r++) {
        if (rows[r] < 0 || rows[r] >= nq) {
            PyErr_SetString(PyExc_ValueError, "a row is out of bounds");
            release_all(v, 10);
            return NULL;
        }
    }
    int64_t bad = -1;
    Py_BEGIN_ALLOW_THREADS
    score_loop(v[0].buf, wide, lo, hi, rows, nrows, row_word, v[5].buf, v[6].buf, v[7].buf, radius, v[8].buf,
               v[9].buf, images, &bad);
    Py_END_ALLOW_THREADS
    release_all(v, 10);
    if (bad >= 0) {
        PyErr_Format(PyExc_ValueError, "posting %lld names an image outside the run", (long long)bad);
        return NULL;
    }
    Py_RETURN_NONE;
}

static PyMethodDef methods[] = {
    {"knn", knn, METH_VARARGS,
     "knn(queries, nq, codes, n, bytes, k, distances, indices): each query's k nearest codes."},
    {"mutual", mutual, METH_VARARGS,
     "mutual(queries, nq, codes, n, bytes, distances, indices, code_distances, code_nearest): each query's "
     "two nearest codes and each code's nearest query."},
    {"score_postings", score_postings, METH_VARARGS,
     "score_postings(offsets, wide, postings, lo, hi, nq, rows, row_word, words, word_idf, nrows, row_sig, "
     "sig, radius, last_word, scores, images): add the IDF of each row's word to the images of its postings."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "_hamming", NULL, -1, methods};

PyMODINIT_FUNC PyInit__hamming(void) { return PyModule_Create(&module); }
