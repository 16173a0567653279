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
 *
 * solve_all (below) also prunes a branch as soon as a placement walls in an empty
 * cell, or an empty pair of cells, that no remaining piece is small enough to fill.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <stdint.h>
#include <string.h>

typedef struct {
    const uint64_t *masks;
    const int32_t *start;
    const uint64_t *adj; /* per placement: shape cells next to it (NULL: no pruning) */
    const uint64_t *nbr; /* per cell: its face neighbours in the shape */
    int min_size;        /* cells of the smallest piece */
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
            uint64_t next = filled | m;
            if (s->adj) {
                /* An empty cell walled in by this placement can never be covered
                 * (every piece has two or more cells): skip the branch. */
                uint64_t around = s->adj[k] & ~next;
                int dead = 0;
                while (around) {
                    int c = __builtin_ctzll(around);
                    around &= around - 1;
                    uint64_t open = s->nbr[c] & ~next;
                    if (!open) { dead = 1; break; }
                    /* A two-cell pocket is as dead when every piece has three or more. */
                    if (s->min_size >= 3 && !(open & (open - 1)) &&
                        (s->nbr[__builtin_ctzll(open)] & ~next) == ((uint64_t)1 << c)) { dead = 1; break; }
                }
                if (dead) continue;
            }
            s->chosen[j] = k;
            if (!fill(s, next, used | (1u << j))) return 0;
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


/* ---------------------------------------------------------------------------------
 * solve_all: the whole solve in one call (placements, symmetry group, fixed piece,
 * search, reduction). It mirrors, step by step and in the same order, the NumPy
 * path of solver.py (PlacementTable, _choose_fixed_piece, _solution_chunks), so
 * both give the same placements and the same solutions in the same order.
 *
 * solve_all(cells, ext, sizes, n_orients, orient_labels, orient_cells, mirror,
 *           group_mats, limit)
 *   cells        int32 (N, 3): shape cells in search order (N <= 64)
 *   ext          (ex, ey, ez) bounding box of the cells
 *   sizes        int32 (n_pieces,) cells per piece
 *   n_orients    int32 (n_pieces,) orientation-class representatives per piece
 *   orient_labels int32 (sum n_orients,) their rotation labels
 *   orient_cells int32 (sum n_orients * size * 3,) their normalised cells
 *   mirror       int32 (n_pieces,) mirror partner per piece, or empty: no reflections
 *   group_mats   int32 (48, 3, 3) the octahedral group, rotations first
 *   limit        stop after this many solutions (0: all)
 * returns (piece, label, offset, rows, solutions, fixes, group, fixed_piece):
 *   int32 bytes of placements (P), (P), (P, 3), (P, kmax) cell indices padded with N;
 *   solutions (S, n_pieces) placement ids; fixes (S,) symmetries fixing each one;
 *   group: indices into group_mats of the symmetries used; fixed_piece: its index.
 * --------------------------------------------------------------------------------- */

typedef struct {
    int32_t *data;
    Py_ssize_t n, cap;
} IntVec;

static int vec_push(IntVec *v, int32_t x) {
    if (v->n == v->cap) {
        Py_ssize_t cap = v->cap ? 2 * v->cap : 1024;
        int32_t *d = (int32_t *)PyMem_RawRealloc(v->data, (size_t)cap * sizeof(int32_t));
        if (!d) return 0;
        v->data = d;
        v->cap = cap;
    }
    v->data[v->n++] = x;
    return 1;
}

/* A set of fixed-length byte keys (open addressing), for canonical labelings. */
typedef struct {
    unsigned char *keys;
    unsigned char *used;
    size_t n, cap, len;
} KeySet;

static uint64_t hash_bytes(const unsigned char *p, size_t len) {
    uint64_t h = 1469598103934665603ull;
    for (size_t i = 0; i < len; i++) { h ^= p[i]; h *= 1099511628211ull; }
    return h;
}

static int keyset_grow(KeySet *s);

/* Returns 1 if inserted (new), 0 if present, -1 on memory error. */
static int keyset_add(KeySet *s, const unsigned char *key) {
    if (2 * (s->n + 1) > s->cap && !keyset_grow(s)) return -1;
    size_t i = hash_bytes(key, s->len) & (s->cap - 1);
    while (s->used[i]) {
        if (memcmp(s->keys + i * s->len, key, s->len) == 0) return 0;
        i = (i + 1) & (s->cap - 1);
    }
    s->used[i] = 1;
    memcpy(s->keys + i * s->len, key, s->len);
    s->n++;
    return 1;
}

static int keyset_grow(KeySet *s) {
    size_t cap = s->cap ? 2 * s->cap : 256;
    unsigned char *keys = (unsigned char *)PyMem_RawMalloc(cap * s->len);
    unsigned char *used = (unsigned char *)PyMem_RawCalloc(cap, 1);
    if (!keys || !used) { PyMem_RawFree(keys); PyMem_RawFree(used); return 0; }
    KeySet old = *s;
    s->keys = keys; s->used = used; s->cap = cap; s->n = 0;
    for (size_t i = 0; i < old.cap; i++)
        if (old.used[i]) keyset_add(s, old.keys + i * s->len);
    PyMem_RawFree(old.keys);
    PyMem_RawFree(old.used);
    return 1;
}

typedef struct {
    int n_cells, n_pieces, kmax;
    Py_ssize_t n_place;
    int32_t *piece, *label, *offset, *rows; /* sorted placements */
    uint64_t *masks;
    int32_t *start;
    int n_group;
    int32_t group[48];
    int32_t perm[48][64];
    int32_t pmap[48][32];
} Table;

static void table_free(Table *t) {
    PyMem_RawFree(t->piece); PyMem_RawFree(t->label); PyMem_RawFree(t->offset);
    PyMem_RawFree(t->rows); PyMem_RawFree(t->masks); PyMem_RawFree(t->start);
}

static uint64_t image_mask(const Table *t, int g, const int32_t *row, int k) {
    uint64_t m = 0;
    for (int i = 0; i < k; i++) m |= (uint64_t)1 << t->perm[g][row[i]];
    return m;
}

/* Index of `mask` among piece j's placements (masks sorted in `pm`, indices in `pid`). */
static int32_t find_mask(const uint64_t *pm, const int32_t *pid, Py_ssize_t n, uint64_t mask) {
    Py_ssize_t lo = 0, hi = n;
    while (lo < hi) {
        Py_ssize_t mid = (lo + hi) / 2;
        if (pm[mid] < mask) lo = mid + 1; else hi = mid;
    }
    return (lo < n && pm[lo] == mask) ? pid[lo] : -1;
}

static void labeling(const Table *t, const int32_t *ids, unsigned char *lab) {
    for (int j = 0; j < t->n_pieces; j++) {
        const int32_t *row = t->rows + (Py_ssize_t)ids[j] * t->kmax;
        for (int i = 0; i < t->kmax && row[i] < t->n_cells; i++) lab[row[i]] = (unsigned char)t->piece[ids[j]];
    }
}

/* Lexicographically smallest image of `lab` under the listed symmetries; counts fixes. */
static int canonical(const Table *t, const unsigned char *lab, const int32_t *sub, int n_sub,
                     unsigned char *best, unsigned char *tmp) {
    int fixes = 0;
    for (int a = 0; a < n_sub; a++) {
        int g = sub[a];
        for (int i = 0; i < t->n_cells; i++) tmp[t->perm[g][i]] = (unsigned char)t->pmap[g][lab[i]];
        if (memcmp(tmp, lab, t->n_cells) == 0) fixes++;
        if (a == 0 || memcmp(tmp, best, t->n_cells) < 0) memcpy(best, tmp, t->n_cells);
    }
    return fixes;
}

static int32_t uf_find(int32_t *uf, int32_t x) {
    while (uf[x] != x) { uf[x] = uf[uf[x]]; x = uf[x]; }
    return x;
}

static void uf_union(int32_t *uf, int32_t a, int32_t b) {
    a = uf_find(uf, a);
    b = uf_find(uf, b);
    if (a < b) uf[b] = a; else if (b < a) uf[a] = b;
}

/* Multiplication table of the 48-element octahedral group (indices of group_mats). */
static int oh_mul[48][48];
static int oh_ready = 0;

static void oh_init(const int32_t *mats) {
    for (int a = 0; a < 48; a++)
        for (int b = 0; b < 48; b++) {
            int32_t p[9];
            for (int r = 0; r < 3; r++)
                for (int c = 0; c < 3; c++)
                    p[3 * r + c] = mats[9 * a + 3 * r] * mats[9 * b + c] + mats[9 * a + 3 * r + 1] * mats[9 * b + 3 + c] +
                                   mats[9 * a + 3 * r + 2] * mats[9 * b + 6 + c];
            oh_mul[a][b] = -1;
            for (int q = 0; q < 48; q++)
                if (memcmp(p, mats + 9 * q, sizeof(p)) == 0) { oh_mul[a][b] = q; break; }
        }
    oh_ready = 1;
}

/* A generating set (positions in t->group) of the subgroup `sub`, chosen greedily. */
static int subgroup_generators(const Table *t, const int *sub, int n_sub, int *gens) {
    int in_closure[48] = {0};
    int closure[48], n_closure = 1, n_gens = 0;
    closure[0] = 0; /* OCTAHEDRAL_GROUP[0] is the identity */
    in_closure[0] = 1;
    for (int a = 0; a < n_sub; a++) {
        int e = t->group[sub[a]];
        if (in_closure[e]) continue;
        gens[n_gens++] = sub[a];
        for (int q = 0; q < n_closure; q++) { /* closure grows while we walk it */
            for (int g = 0; g < n_gens; g++) {
                int y = oh_mul[closure[q]][t->group[gens[g]]];
                if (y >= 0 && !in_closure[y]) { in_closure[y] = 1; closure[n_closure++] = y; }
            }
        }
    }
    return n_gens;
}

static PyObject *solve_all(PyObject *self, PyObject *args) {
    Py_buffer b_cells, b_sizes, b_norient, b_olabels, b_ocells, b_mirror, b_mats;
    int ex, ey, ez;
    Py_ssize_t limit;
    if (!PyArg_ParseTuple(args, "y*(iii)y*y*y*y*y*y*n", &b_cells, &ex, &ey, &ez, &b_sizes,
                          &b_norient, &b_olabels, &b_ocells, &b_mirror, &b_mats, &limit))
        return NULL;
    PyObject *result = NULL;
    Table t;
    memset(&t, 0, sizeof(t));
    int32_t *grid = NULL, *gen = NULL, *count = NULL;
    uint64_t *pm = NULL;
    int32_t *pid = NULL, *orbit_ids = NULL, *uf = NULL, *best_reps = NULL, *best_stabs = NULL, *cur_reps = NULL, *cur_stabs = NULL;
    unsigned char *lab = NULL, *canon = NULL, *tmp = NULL;
    int32_t *best_nstab = NULL;
    uint64_t *adj = NULL;
    IntVec sol_vec = {0}, fix_vec = {0};
    KeySet seen = {0};
    int mem_error = 0;

    const int n_cells = (int)(b_cells.len / (3 * sizeof(int32_t)));
    const int n_pieces = (int)(b_sizes.len / sizeof(int32_t));
    const int32_t *cells = (const int32_t *)b_cells.buf;
    const int32_t *sizes = (const int32_t *)b_sizes.buf;
    const int32_t *norient = (const int32_t *)b_norient.buf;
    const int32_t *olabels = (const int32_t *)b_olabels.buf;
    const int32_t *ocells = (const int32_t *)b_ocells.buf;
    const int32_t *mirror = b_mirror.len ? (const int32_t *)b_mirror.buf : NULL;
    const int32_t *mats = (const int32_t *)b_mats.buf;
    if (n_cells < 1 || n_cells > 64 || n_pieces < 1 || n_pieces > 32 || ex < 1 || ey < 1 || ez < 1 ||
        b_mats.len != 48 * 9 * (Py_ssize_t)sizeof(int32_t) ||
        (mirror && b_mirror.len != n_pieces * (Py_ssize_t)sizeof(int32_t))) {
        PyErr_SetString(PyExc_ValueError, "_exact_cover.solve_all: inconsistent arguments");
        goto done;
    }
    if (!oh_ready) oh_init(mats);
    t.n_cells = n_cells;
    t.n_pieces = n_pieces;
    t.kmax = 0;
    for (int j = 0; j < n_pieces; j++) if (sizes[j] > t.kmax) t.kmax = sizes[j];
    if (t.kmax > 64) { PyErr_SetString(PyExc_ValueError, "piece too large"); goto done; }
    const int kmax = t.kmax;

    /* Grid of cell indices. */
    Py_ssize_t n_grid = (Py_ssize_t)ex * ey * ez;
    grid = (int32_t *)PyMem_RawMalloc(n_grid * sizeof(int32_t));
    if (!grid) { mem_error = 1; goto done; }
    for (Py_ssize_t i = 0; i < n_grid; i++) grid[i] = -1;
    for (int i = 0; i < n_cells; i++) grid[((Py_ssize_t)cells[3 * i] * ey + cells[3 * i + 1]) * ez + cells[3 * i + 2]] = i;

    /* Placements in generation order: piece, orientation, offset (x, y, z; z fastest). */
    Py_ssize_t gen_cap = 0;
    for (int j = 0; j < n_pieces; j++) gen_cap += (Py_ssize_t)norient[j] * n_grid;
    Py_ssize_t stride = 5 + kmax; /* piece, label, ox, oy, oz, rows... */
    gen = (int32_t *)PyMem_RawMalloc((gen_cap ? gen_cap : 1) * stride * sizeof(int32_t));
    if (!gen) { mem_error = 1; goto done; }
    Py_ssize_t n_gen = 0;
    {
        const int32_t *oc = ocells;
        const int32_t *ol = olabels;
        for (int j = 0; j < n_pieces; j++) {
            int k = sizes[j];
            for (int o = 0; o < norient[j]; o++, oc += 3 * k, ol++) {
                for (int ox = 0; ox < ex; ox++)
                for (int oy = 0; oy < ey; oy++)
                for (int oz = 0; oz < ez; oz++) {
                    int32_t *rec = gen + n_gen * stride;
                    int ok = 1;
                    for (int c = 0; c < k; c++) {
                        int x = ox + oc[3 * c], y = oy + oc[3 * c + 1], z = oz + oc[3 * c + 2];
                        if (x >= ex || y >= ey || z >= ez) { ok = 0; break; }
                        int32_t idx = grid[((Py_ssize_t)x * ey + y) * ez + z];
                        if (idx < 0) { ok = 0; break; }
                        /* insertion sort into rec[5..] */
                        int pos = c;
                        while (pos > 0 && rec[5 + pos - 1] > idx) { rec[5 + pos] = rec[5 + pos - 1]; pos--; }
                        rec[5 + pos] = idx;
                    }
                    if (!ok) continue;
                    for (int c = k; c < kmax; c++) rec[5 + c] = n_cells;
                    rec[0] = j; rec[1] = *ol; rec[2] = ox; rec[3] = oy; rec[4] = oz;
                    n_gen++;
                }
            }
        }
    }

    /* Stable counting sort by (lowest cell, piece); the bucket offsets are `start`. */
    Py_ssize_t n_keys = (Py_ssize_t)n_cells * n_pieces;
    count = (int32_t *)PyMem_RawCalloc(n_keys + 1, sizeof(int32_t));
    t.start = (int32_t *)PyMem_RawMalloc((n_keys + 1) * sizeof(int32_t));
    t.n_place = n_gen;
    Py_ssize_t np_alloc = n_gen ? n_gen : 1;
    t.piece = (int32_t *)PyMem_RawMalloc(np_alloc * sizeof(int32_t));
    t.label = (int32_t *)PyMem_RawMalloc(np_alloc * sizeof(int32_t));
    t.offset = (int32_t *)PyMem_RawMalloc(np_alloc * 3 * sizeof(int32_t));
    t.rows = (int32_t *)PyMem_RawMalloc(np_alloc * kmax * sizeof(int32_t));
    t.masks = (uint64_t *)PyMem_RawMalloc(np_alloc * sizeof(uint64_t));
    if (!count || !t.start || !t.piece || !t.label || !t.offset || !t.rows || !t.masks) { mem_error = 1; goto done; }
    for (Py_ssize_t i = 0; i < n_gen; i++) {
        const int32_t *rec = gen + i * stride;
        count[rec[5] * n_pieces + rec[0] + 1]++;
    }
    for (Py_ssize_t key = 0; key < n_keys; key++) count[key + 1] += count[key];
    memcpy(t.start, count, (n_keys + 1) * sizeof(int32_t));
    for (Py_ssize_t i = 0; i < n_gen; i++) {
        const int32_t *rec = gen + i * stride;
        Py_ssize_t dst = count[rec[5] * n_pieces + rec[0]]++;
        t.piece[dst] = rec[0];
        t.label[dst] = rec[1];
        t.offset[3 * dst] = rec[2]; t.offset[3 * dst + 1] = rec[3]; t.offset[3 * dst + 2] = rec[4];
        uint64_t m = 0;
        for (int c = 0; c < kmax; c++) {
            t.rows[dst * kmax + c] = rec[5 + c];
            if (rec[5 + c] < n_cells) m |= (uint64_t)1 << rec[5 + c];
        }
        t.masks[dst] = m;
    }

    /* Face neighbours of each cell, and the cells around each placement, for pruning. */
    uint64_t nbr[64];
    for (int i = 0; i < n_cells; i++) {
        nbr[i] = 0;
        static const int d[6][3] = {{1,0,0},{-1,0,0},{0,1,0},{0,-1,0},{0,0,1},{0,0,-1}};
        for (int q = 0; q < 6; q++) {
            int x = cells[3 * i] + d[q][0], y = cells[3 * i + 1] + d[q][1], z = cells[3 * i + 2] + d[q][2];
            if (x < 0 || y < 0 || z < 0 || x >= ex || y >= ey || z >= ez) continue;
            int32_t idx = grid[((Py_ssize_t)x * ey + y) * ez + z];
            if (idx >= 0) nbr[i] |= (uint64_t)1 << idx;
        }
    }
    int min_size = 64;
    for (int j = 0; j < n_pieces; j++) if (sizes[j] < min_size) min_size = sizes[j];
    adj = (uint64_t *)PyMem_RawMalloc(np_alloc * sizeof(uint64_t));
    if (!adj) { mem_error = 1; goto done; }
    for (Py_ssize_t i = 0; i < t.n_place; i++) {
        uint64_t a = 0, m = t.masks[i];
        for (int c = 0; c < kmax; c++) if (t.rows[i * kmax + c] < n_cells) a |= nbr[t.rows[i * kmax + c]];
        adj[i] = a & ~m;
    }

    /* Symmetry group of the shape: images normalised to the origin must hit the cells. */
    t.n_group = 0;
    for (int g = 0; g < 48; g++) {
        if (g >= 24 && !mirror) continue;
        const int32_t *M = mats + 9 * g;
        int mn[3] = {INT32_MAX, INT32_MAX, INT32_MAX};
        int img[64][3];
        for (int i = 0; i < n_cells; i++) {
            for (int r = 0; r < 3; r++) {
                img[i][r] = M[3 * r] * cells[3 * i] + M[3 * r + 1] * cells[3 * i + 1] + M[3 * r + 2] * cells[3 * i + 2];
                if (img[i][r] < mn[r]) mn[r] = img[i][r];
            }
        }
        int ok = 1;
        int G = t.n_group;
        for (int i = 0; i < n_cells && ok; i++) {
            int x = img[i][0] - mn[0], y = img[i][1] - mn[1], z = img[i][2] - mn[2];
            if (x >= ex || y >= ey || z >= ez) { ok = 0; break; }
            int32_t idx = grid[((Py_ssize_t)x * ey + y) * ez + z];
            if (idx < 0) ok = 0; else t.perm[G][i] = idx;
        }
        if (!ok) continue;
        t.group[G] = g;
        for (int j = 0; j < n_pieces; j++) t.pmap[G][j] = (g >= 24) ? mirror[j] : j;
        t.n_group++;
    }

    /* Fixed piece: orbit representatives of each piece's placements under its subgroup. */
    pm = (uint64_t *)PyMem_RawMalloc(np_alloc * sizeof(uint64_t));
    pid = (int32_t *)PyMem_RawMalloc(np_alloc * sizeof(int32_t));
    orbit_ids = (int32_t *)PyMem_RawMalloc(np_alloc * sizeof(int32_t));
    uf = (int32_t *)PyMem_RawMalloc(np_alloc * sizeof(int32_t));
    best_reps = (int32_t *)PyMem_RawMalloc(np_alloc * sizeof(int32_t));
    best_stabs = (int32_t *)PyMem_RawMalloc(np_alloc * 48 * sizeof(int32_t));
    cur_reps = (int32_t *)PyMem_RawMalloc(np_alloc * sizeof(int32_t));
    cur_stabs = (int32_t *)PyMem_RawMalloc(np_alloc * 48 * sizeof(int32_t));
    if (!pm || !pid || !orbit_ids || !uf || !best_reps || !best_stabs || !cur_reps || !cur_stabs) { mem_error = 1; goto done; }
    best_nstab = (int32_t *)PyMem_RawMalloc(np_alloc * sizeof(int32_t));
    int32_t *cur_nstab = (int32_t *)PyMem_RawMalloc(np_alloc * sizeof(int32_t));
    if (!best_nstab || !cur_nstab) { PyMem_RawFree(best_nstab); PyMem_RawFree(cur_nstab); mem_error = 1; goto done; }
    int fixed = -1, best_not_full = 0;
    Py_ssize_t best_work = 0, n_best = 0;
    for (int j = 0; j < n_pieces; j++) {
        Py_ssize_t n = 0;
        for (Py_ssize_t i = 0; i < t.n_place; i++) if (t.piece[i] == j) orbit_ids[n++] = (int32_t)i;
        if (n == 0) continue;
        int sub[48], n_sub = 0;
        for (int a = 0; a < t.n_group; a++) if (t.pmap[a][j] == j) sub[n_sub++] = a;
        int not_full = n_sub != t.n_group;
        /* A piece that a reflection maps elsewhere is taken only when nothing else is left. */
        if (fixed >= 0 && not_full > best_not_full) continue;
        for (Py_ssize_t i = 0; i < n; i++) { pm[i] = t.masks[orbit_ids[i]]; pid[i] = (int32_t)i; }
        for (Py_ssize_t i = 1; i < n; i++) { /* insertion sort by mask: n is a few hundred */
            uint64_t m = pm[i]; int32_t d = pid[i]; Py_ssize_t q = i;
            while (q > 0 && pm[q - 1] > m) { pm[q] = pm[q - 1]; pid[q] = pid[q - 1]; q--; }
            pm[q] = m; pid[q] = d;
        }
        /* Orbits are the connected components of the subgroup's generators acting on
         * the placements (union-find, the smaller id is the root); each root is its
         * orbit's representative, and only representatives need their stabilizer. */
        int gens[48], n_gens = subgroup_generators(&t, sub, n_sub, gens);
        for (Py_ssize_t i = 0; i < n; i++) uf[i] = (int32_t)i;
        for (int a = 0; a < n_gens; a++) {
            for (Py_ssize_t i = 0; i < n; i++) {
                const int32_t *row = t.rows + (Py_ssize_t)orbit_ids[i] * kmax;
                int32_t img = find_mask(pm, pid, n, image_mask(&t, gens[a], row, sizes[j]));
                if (img >= 0) uf_union(uf, (int32_t)i, img);
            }
        }
        Py_ssize_t n_reps = 0, n_nontrivial = 0;
        for (Py_ssize_t i = 0; i < n; i++) {
            if (uf_find(uf, (int32_t)i) != i) continue;
            const int32_t *row = t.rows + (Py_ssize_t)orbit_ids[i] * kmax;
            int n_st = 0;
            int32_t st[48];
            for (int a = 0; a < n_sub; a++)
                if (find_mask(pm, pid, n, image_mask(&t, sub[a], row, sizes[j])) == i) st[n_st++] = sub[a];
            cur_reps[n_reps] = orbit_ids[i];
            cur_nstab[n_reps] = n_st;
            memcpy(cur_stabs + n_reps * 48, st, n_st * sizeof(int32_t));
            if (n_st > 1) n_nontrivial++;
            n_reps++;
        }
        Py_ssize_t work = n_reps + 2 * n_nontrivial;
        if (fixed < 0 || not_full < best_not_full || work < best_work) {
            fixed = j; best_not_full = not_full; best_work = work; n_best = n_reps;
            memcpy(best_reps, cur_reps, n_reps * sizeof(int32_t));
            memcpy(best_nstab, cur_nstab, n_reps * sizeof(int32_t));
            memcpy(best_stabs, cur_stabs, n_reps * 48 * sizeof(int32_t));
        }
    }
    PyMem_RawFree(cur_nstab);
    int best_full = !best_not_full;

    /* Search each representative, reduce, collect. */
    lab = (unsigned char *)PyMem_RawMalloc(n_cells + 1);
    canon = (unsigned char *)PyMem_RawMalloc(n_cells + 1);
    tmp = (unsigned char *)PyMem_RawMalloc(n_cells + 1);
    if (!lab || !canon || !tmp) { mem_error = 1; goto done; }
    seen.len = (size_t)n_cells;
    int32_t all_group[48];
    for (int a = 0; a < t.n_group; a++) all_group[a] = a;
    Py_ssize_t n_found = 0;
    Search s;
    memset(&s, 0, sizeof(s));
    s.masks = t.masks;
    s.start = t.start;
    s.adj = min_size >= 2 ? adj : NULL;
    s.nbr = nbr;
    s.min_size = min_size;
    s.n_pieces = n_pieces;
    s.full = ~(uint64_t)0;
    uint64_t outside = n_cells == 64 ? 0 : (~(uint64_t)0) << n_cells;
    for (Py_ssize_t r = 0; r < n_best && !mem_error; r++) {
        if (limit > 0 && n_found >= limit) break;
        int32_t rep = best_reps[r];
        s.n_out = 0;
        s.limit = limit > 0 ? limit - n_found : 0;
        s.chosen[fixed] = rep;
        fill(&s, outside | t.masks[rep], 1u << fixed);
        if (s.failed) { mem_error = 1; break; }
        int trivial = best_full && best_nstab[r] == 1;
        const int32_t *sub = best_full ? (const int32_t *)(best_stabs + r * 48) : (const int32_t *)all_group;
        int n_sub = best_full ? best_nstab[r] : t.n_group;
        for (Py_ssize_t q = 0; q < s.n_out; q++) {
            const int32_t *ids = s.out + q * n_pieces;
            int fixes = 1;
            if (!trivial) {
                labeling(&t, ids, lab);
                fixes = canonical(&t, lab, sub, n_sub, canon, tmp);
                int added = keyset_add(&seen, canon);
                if (added < 0) { mem_error = 1; break; }
                if (!added) continue;
            }
            for (int j = 0; j < n_pieces; j++) if (!vec_push(&sol_vec, ids[j])) { mem_error = 1; break; }
            if (!vec_push(&fix_vec, fixes)) { mem_error = 1; break; }
            n_found++;
            if (limit > 0 && n_found >= limit) break;
        }
    }
    PyMem_RawFree(s.out);
    if (mem_error) { PyErr_NoMemory(); goto done; }

    {
        int32_t group_ids[48];
        for (int a = 0; a < t.n_group; a++) group_ids[a] = t.group[a];
        result = Py_BuildValue(
            "(y#y#y#y#y#y#y#i)",
            (const char *)t.piece, t.n_place * (Py_ssize_t)sizeof(int32_t),
            (const char *)t.label, t.n_place * (Py_ssize_t)sizeof(int32_t),
            (const char *)t.offset, t.n_place * 3 * (Py_ssize_t)sizeof(int32_t),
            (const char *)t.rows, t.n_place * kmax * (Py_ssize_t)sizeof(int32_t),
            (const char *)sol_vec.data, sol_vec.n * (Py_ssize_t)sizeof(int32_t),
            (const char *)fix_vec.data, fix_vec.n * (Py_ssize_t)sizeof(int32_t),
            (const char *)group_ids, t.n_group * (Py_ssize_t)sizeof(int32_t),
            fixed);
    }

done:
    if (mem_error && !PyErr_Occurred()) PyErr_NoMemory();
    table_free(&t);
    PyMem_RawFree(grid); PyMem_RawFree(gen); PyMem_RawFree(count);
    PyMem_RawFree(pm); PyMem_RawFree(pid); PyMem_RawFree(orbit_ids); PyMem_RawFree(uf);
    PyMem_RawFree(best_reps); PyMem_RawFree(best_stabs); PyMem_RawFree(cur_reps); PyMem_RawFree(cur_stabs);
    PyMem_RawFree(lab); PyMem_RawFree(canon); PyMem_RawFree(tmp);
    PyMem_RawFree(best_nstab);
    PyMem_RawFree(adj);
    PyMem_RawFree(sol_vec.data); PyMem_RawFree(fix_vec.data);
    PyMem_RawFree(seen.keys); PyMem_RawFree(seen.used);
    PyBuffer_Release(&b_cells); PyBuffer_Release(&b_sizes); PyBuffer_Release(&b_norient);
    PyBuffer_Release(&b_olabels); PyBuffer_Release(&b_ocells); PyBuffer_Release(&b_mirror);
    PyBuffer_Release(&b_mats);
    return result;
}

static PyMethodDef methods[] = {
    {"search", search, METH_VARARGS, "Exact-cover search with one piece fixed; see the module source."},
    {"solve_all", solve_all, METH_VARARGS, "Placements, symmetry, search and reduction in one call; see the source."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT, "_exact_cover", "Compiled exact-cover kernel of soma_drake.core.solver.", -1, methods,
};

PyMODINIT_FUNC PyInit__exact_cover(void) { return PyModule_Create(&module); }
