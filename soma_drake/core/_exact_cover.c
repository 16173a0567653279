/* Exact-cover search kernel for soma_drake.core.solver (paper Algorithm 1).
 *
 * Cells are bits of a 64-bit word. The search always fills the lowest empty cell:
 * the piece that covers it must have that cell as its own lowest cell, so the
 * candidates are the placements listed under (cell, piece). Every exact cover is
 * found exactly once. The caller fixes one piece's placement (symmetry breaking)
 * before the search starts. The pure-Python twin is solver._search_python; both
 * must give the same solutions in the same order.
 *
 * search(masks, start, n_cells, n_pieces, fixed_mask, fixed_piece, fixed_id, limit)
 *   masks : bytes-like of uint64, one per placement, sorted by (lowest cell, piece)
 *   start : bytes-like of int32, n_cells * n_pieces + 1 offsets into masks
 *   returns bytes of int32 rows, n_pieces per solution: the placement chosen per piece
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <stdint.h>
#include <string.h>

typedef struct {
    const uint64_t *masks;
    const int32_t *start;
    int n_pieces;
    uint64_t full;
    int32_t chosen[64];
    int32_t *out;
    Py_ssize_t n_out;
    Py_ssize_t cap_out;
    Py_ssize_t limit;
    int failed;
} Search;

static int record(Search *s) {
    if (s->n_out == s->cap_out) {
        Py_ssize_t cap = s->cap_out ? 2 * s->cap_out : 256;
        int32_t *grown = (int32_t *)PyMem_RawRealloc(s->out, (size_t)cap * s->n_pieces * sizeof(int32_t));
        if (!grown) { s->failed = 1; return 0; }
        s->out = grown;
        s->cap_out = cap;
    }
    memcpy(s->out + s->n_out * s->n_pieces, s->chosen, s->n_pieces * sizeof(int32_t));
    s->n_out++;
    return !(s->limit > 0 && s->n_out >= s->limit);
}

/* Returns 0 to stop the whole search (limit reached or out of memory). */
static int fill(Search *s, uint64_t filled, uint32_t used) {
    if (filled == s->full) return record(s);
    int cell = __builtin_ctzll(~filled);
    const int32_t *row = s->start + (Py_ssize_t)cell * s->n_pieces;
    for (int j = 0; j < s->n_pieces; j++) {
        if (used & (1u << j)) continue;
        for (int32_t k = row[j]; k < row[j + 1]; k++) {
            uint64_t m = s->masks[k];
            if (m & filled) continue;
            s->chosen[j] = k;
            if (!fill(s, filled | m, used | (1u << j))) return 0;
        }
    }
    return 1;
}

static PyObject *search(PyObject *self, PyObject *args) {
    Py_buffer masks, start;
    int n_cells, n_pieces, fixed_piece, fixed_id;
    unsigned long long fixed_mask;
    Py_ssize_t limit;
    if (!PyArg_ParseTuple(args, "y*y*iiKiin", &masks, &start, &n_cells, &n_pieces,
                          &fixed_mask, &fixed_piece, &fixed_id, &limit))
        return NULL;
    PyObject *result = NULL;
    if (n_cells < 1 || n_cells > 64 || n_pieces < 1 || n_pieces > 32 ||
        fixed_piece < 0 || fixed_piece >= n_pieces ||
        start.len != (Py_ssize_t)((n_cells * n_pieces + 1) * sizeof(int32_t)) ||
        masks.len % sizeof(uint64_t) != 0) {
        PyErr_SetString(PyExc_ValueError, "_exact_cover.search: inconsistent arguments");
        goto done;
    }
    Search s;
    memset(&s, 0, sizeof(s));
    s.masks = (const uint64_t *)masks.buf;
    s.start = (const int32_t *)start.buf;
    s.n_pieces = n_pieces;
    s.full = ~(uint64_t)0;
    s.limit = limit;
    uint64_t outside = n_cells == 64 ? 0 : (~(uint64_t)0) << n_cells;
    s.chosen[fixed_piece] = fixed_id;
    Py_BEGIN_ALLOW_THREADS
    fill(&s, outside | (uint64_t)fixed_mask, 1u << fixed_piece);
    Py_END_ALLOW_THREADS
    if (s.failed) {
        PyErr_NoMemory();
    } else {
        result = PyBytes_FromStringAndSize((const char *)s.out,
                                           s.n_out * n_pieces * (Py_ssize_t)sizeof(int32_t));
    }
    PyMem_RawFree(s.out);
done:
    PyBuffer_Release(&masks);
    PyBuffer_Release(&start);
    return result;
}

static PyMethodDef methods[] = {
    {"search", search, METH_VARARGS, "Exact-cover search with one piece fixed; see the module source."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT, "_exact_cover", "Compiled exact-cover kernel of soma_drake.core.solver.", -1, methods,
};

PyMODINIT_FUNC PyInit__exact_cover(void) { return PyModule_Create(&module); }
