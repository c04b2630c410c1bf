/* The steady lane: the daemon's steady state (whole frames, all measured, nothing held) in C.
 *
 * See mocapd/daemon/lane.py for what it is and when it runs. In short: for one read of whole
 * binary records that the decoder accepted, it does what FrameAssembler._steady_run,
 * FrameStore.append and Encoder.encode do for such a read, to the same bits, or declines and
 * changes nothing, and the Python path takes the read. It knows nothing of devices or JSON
 * field names: the record offsets, the learned header bytes and every text come from Python.
 *
 * Every float operation is the one numpy does on the Python path, in the same order
 * (compiled with -ffp-contract=off, so no multiply-add is fused): the lane's frames, stored
 * values and payloads are bit for bit those of the Python path, which
 * tests/daemon/test_lane.py checks.
 */
#define PY_SSIZE_T_CLEAN
#define _GNU_SOURCE /* memmem */
#include <Python.h>
#include <math.h>
#include <stdint.h>
#include <string.h>

#define MAX_FRAMES 8     /* frames.STEADY_MAX_FRAMES */
#define MAX_STATIONS 64
#define MAX_WIDTH 10     /* position 3, Euler 3, quaternion 4 */
#define N_ARRAYS 12
#define WRAP 4294967296ULL  /* frames.WRAP */
#define LIMIT 1e11       /* wire: 10 ** (_INT_DIGITS + _FIXED) */
#define FIXED 1000000LL  /* wire: numbers as integer counts of 1e-6 */

enum { A_SEQ, A_TIME, A_ARRIVAL, A_STATE, A_REASON, A_POS, A_EULER, A_QUAT, A_ERROR, A_DECIDED,
       A_LOST_OPEN, A_LAST_RAW };

typedef struct {
    PyObject_HEAD
    Py_ssize_t size, hsize, n_st, width, cap;
    int n_spans;
    Py_ssize_t span_off[3], span_count[3];
    int raw_col[MAX_WIDTH];      /* raw column (0..9) of each value */
    int euler_at, quat_at;       /* index of the first Euler / quaternion value; -1: absent */
    Py_ssize_t ts_off, fc_off;
    int ts_width, fc_width;      /* bytes; 0: not in the records */
    int stale;                   /* stale repeats are marked (the lane then declines them) */
    double scale, period;
    double mul[10], up[10];      /* per number of an entry: 10**decimals, 10**(6 - decimals) */
    int decimals[10];
    unsigned char *headers;      /* learned: n_st * hsize bytes */
    int has_headers;
    PyObject *texts;             /* tuple of bytes, kept alive for the pointers below */
    const char *head[3];         /* '{"v":1,"seq":', ',"time":', ',"stations":[' */
    Py_ssize_t head_len[3];
    const char *prefix[MAX_STATIONS];
    Py_ssize_t prefix_len[MAX_STATIONS];
    const char *label[2];        /* '],"euler":[', '],"quat":[' */
    Py_ssize_t label_len[2];
    const char *end;             /* '}]}' */
    Py_ssize_t end_len;
    PyObject *start;             /* bytes: a record's first bytes */
    /* Learned with the headers: the record bytes the pattern does not allow every value of,
     * and the 256-bit set of the values it allows at each (FixedRecordFraming.allowed_bytes). */
    Py_ssize_t n_checked;
    Py_ssize_t *checked;
    unsigned char *allowed;
    Py_buffer arrays[N_ARRAYS];
    int n_held;
    char *out;
    Py_ssize_t out_cap;
} Lane;

#if !defined(__BYTE_ORDER__) || __BYTE_ORDER__ != __ORDER_LITTLE_ENDIAN__
#error "the steady lane reads the records' little-endian fields in place"
#endif

static uint64_t read_uint(const unsigned char *p, int width) {
    uint32_t v4;
    uint16_t v2;
    switch (width) {
    case 4: memcpy(&v4, p, 4); return v4;
    case 2: memcpy(&v2, p, 2); return v2;
    default: return p[0];
    }
}

static double read_f32(const unsigned char *p) {
    float f;
    memcpy(&f, p, 4);
    return (double)f;
}

static int same_bits(double a, double b) { return memcmp(&a, &b, sizeof a) == 0; }

/* frames.euler_to_quat for one entry, in numpy's order of operations. */
static void euler_to_quat(const double *e, double *q) {
    const double half = Py_MATH_PI / 360.0; /* frames._HALF_RADIAN */
    double cs[3][2];
    for (int a = 0; a < 3; a++) {
        double h = e[a] * half;
        cs[a][0] = cos(h);
        cs[a][1] = sin(h);
    }
    double t[8];
    for (int i = 0; i < 2; i++)
        for (int j = 0; j < 2; j++) {
            double ab = cs[0][i] * cs[1][j];
            for (int k = 0; k < 2; k++) t[4 * i + 2 * j + k] = ab * cs[2][k];
        }
    /* The sign matrix of frames._EULER_QUAT_SIGNS: two terms per component. */
    q[0] = t[0] + t[7];
    q[1] = t[1] - t[6];
    q[2] = t[2] + t[5];
    q[3] = t[4] - t[3];
    if (q[0] < 0) for (int c = 0; c < 4; c++) q[c] *= -1.0;
}

static const char DIGIT_PAIRS[201] =
    "00010203040506070809101112131415161718192021222324252627282930313233343536373839"
    "40414243444546474849505152535455565758596061626364656667686970717273747576777879"
    "8081828384858687888990919293949596979899";

/* A non-negative integer in decimal, as %d prints it: two digits a step. */
static void put_uint(char **w, unsigned long long v) {
    char digits[24];
    int nd = 24;
    while (v >= 100) {
        unsigned d = (unsigned)(v % 100) * 2;
        v /= 100;
        digits[--nd] = DIGIT_PAIRS[d + 1];
        digits[--nd] = DIGIT_PAIRS[d];
    }
    if (v >= 10) {
        digits[--nd] = DIGIT_PAIRS[2 * v + 1];
        digits[--nd] = DIGIT_PAIRS[2 * v];
    } else {
        digits[--nd] = (char)('0' + v);
    }
    memcpy(*w, digits + nd, (size_t)(24 - nd));
    *w += 24 - nd;
}

/* One number as the wire encoder prints it; 0 if it is not printable (the entry would go out
 * lost, which only the Python path does). */
static int put_number(char **w, double v, double mul, double up, int decimals) {
    double y = rint(v * mul);
    int neg = y < 0;
    y = fabs(y) * up;
    if (!(y < LIMIT)) return 0;
    long long n = (long long)y;
    long long ip = n / FIXED;
    unsigned frac = (unsigned)(n - ip * FIXED);
    char fraction[6];
    memcpy(fraction, DIGIT_PAIRS + 2 * (frac / 10000), 2);
    memcpy(fraction + 2, DIGIT_PAIRS + 2 * (frac / 100 % 100), 2);
    memcpy(fraction + 4, DIGIT_PAIRS + 2 * (frac % 100), 2);
    if (neg) *(*w)++ = '-';
    put_uint(w, (unsigned long long)ip);
    char *p = *w;
    *p++ = '.';
    memcpy(p, fraction, (size_t)decimals);
    p += decimals;
    *w = p;
    return 1;
}

static void put(char **w, const char *s, Py_ssize_t n) {
    memcpy(*w, s, (size_t)n);
    *w += n;
}

static int text_at(PyObject *texts, Py_ssize_t i, const char **s, Py_ssize_t *n) {
    PyObject *b = PyTuple_GET_ITEM(texts, i);
    if (!PyBytes_Check(b)) {
        PyErr_SetString(PyExc_TypeError, "lane texts must be bytes");
        return -1;
    }
    *s = PyBytes_AS_STRING(b);
    *n = PyBytes_GET_SIZE(b);
    return 0;
}

static void Lane_dealloc(Lane *self) {
    for (int i = 0; i < self->n_held; i++) PyBuffer_Release(&self->arrays[i]);
    PyMem_Free(self->headers);
    PyMem_Free(self->out);
    Py_XDECREF(self->texts);
    Py_XDECREF(self->start);
    PyMem_Free(self->checked);
    PyMem_Free(self->allowed);
    Py_TYPE(self)->tp_free((PyObject *)self);
}

/* Lane(record, values, ints, numbers, texts, arrays): see lane.py's SteadyLane.build. */
static int Lane_init(Lane *self, PyObject *args, PyObject *kw) {
    PyObject *spans, *cols, *texts, *arrays, *start;
    Py_ssize_t size, hsize, n_st, ts_off, fc_off;
    int ts_width, fc_width, stale, euler_at, quat_at, pos_dec, euler_dec, quat_dec;
    double scale, period;
    static char *names[] = {"size", "header_size", "stations", "spans", "columns", "euler_at",
                            "quat_at", "timestamp", "timestamp_width", "frame_count",
                            "frame_count_width", "stale", "scale", "period", "position_decimals",
                            "euler_decimals", "quat_decimals", "texts", "arrays", "start", NULL};
    if (!PyArg_ParseTupleAndKeywords(args, kw, "nnnO!O!iininipddiiiO!O!O!", names, &size, &hsize,
                                     &n_st, &PyTuple_Type, &spans, &PyTuple_Type, &cols,
                                     &euler_at, &quat_at, &ts_off, &ts_width, &fc_off, &fc_width,
                                     &stale, &scale, &period, &pos_dec, &euler_dec, &quat_dec,
                                     &PyTuple_Type, &texts, &PyTuple_Type, &arrays,
                                     &PyBytes_Type, &start))
        return -1;
    if (n_st < 1 || n_st > MAX_STATIONS || PyTuple_GET_SIZE(spans) > 3 ||
        PyTuple_GET_SIZE(cols) > MAX_WIDTH || PyTuple_GET_SIZE(arrays) != N_ARRAYS ||
        PyTuple_GET_SIZE(texts) != 6 + n_st || fc_width < 1 || fc_width > 4 || ts_width < 0 ||
        ts_width > 4 || euler_at < 0) {
        PyErr_SetString(PyExc_ValueError, "lane: unsupported record layout");
        return -1;
    }
    self->size = size;
    self->hsize = hsize;
    self->n_st = n_st;
    self->n_spans = (int)PyTuple_GET_SIZE(spans);
    for (int i = 0; i < self->n_spans; i++) {
        if (!PyArg_ParseTuple(PyTuple_GET_ITEM(spans, i), "nn", &self->span_off[i],
                              &self->span_count[i]))
            return -1;
    }
    self->width = PyTuple_GET_SIZE(cols);
    for (Py_ssize_t i = 0; i < self->width; i++) {
        self->raw_col[i] = (int)PyLong_AsLong(PyTuple_GET_ITEM(cols, i));
        if (PyErr_Occurred()) return -1;
    }
    self->euler_at = euler_at;
    self->quat_at = quat_at;
    self->ts_off = ts_off;
    self->ts_width = ts_width;
    self->fc_off = fc_off;
    self->fc_width = fc_width;
    self->stale = stale;
    self->scale = scale;
    self->period = period;
    for (int c = 0; c < 10; c++) {
        int d = c < 3 ? pos_dec : c < 6 ? euler_dec : quat_dec;
        self->decimals[c] = d;
        self->mul[c] = pow(10.0, d);
        self->up[c] = pow(10.0, 6 - d);
    }
    Py_INCREF(texts);
    self->texts = texts;
    Py_INCREF(start);
    self->start = start;
    for (int i = 0; i < 3; i++)
        if (text_at(texts, i, &self->head[i], &self->head_len[i]) < 0) return -1;
    for (int i = 0; i < 2; i++)
        if (text_at(texts, 3 + i, &self->label[i], &self->label_len[i]) < 0) return -1;
    if (text_at(texts, 5, &self->end, &self->end_len) < 0) return -1;
    /* Per entry at most: its prefix, the two labels, 10 numbers of 13 characters and their
     * separators. */
    Py_ssize_t entries = n_st * (self->label_len[0] + self->label_len[1] + 10 * 14);
    for (Py_ssize_t s = 0; s < n_st; s++) {
        if (text_at(texts, 6 + s, &self->prefix[s], &self->prefix_len[s]) < 0) return -1;
        entries += self->prefix_len[s];
    }
    for (int i = 0; i < N_ARRAYS; i++) {
        if (PyObject_GetBuffer(PyTuple_GET_ITEM(arrays, i), &self->arrays[i],
                               PyBUF_WRITABLE | PyBUF_C_CONTIGUOUS) < 0)
            return -1;
        self->n_held = i + 1;
    }
    self->cap = self->arrays[A_SEQ].len / (Py_ssize_t)sizeof(int64_t);
    /* Bytes per frame-store row (per station for the 2-D and 3-D ones), then the two
     * per-station arrays: what FrameStore, GapPolicy and FrameAssembler allocate. */
    const Py_ssize_t c = self->cap, row[N_ARRAYS] = {8, 8, 8, n_st, n_st, n_st * 24, n_st * 24,
                                                    n_st * 32, n_st * 8, n_st, 0, 0};
    for (int i = 0; i < N_ARRAYS; i++) {
        Py_ssize_t want = i == A_LOST_OPEN ? n_st : i == A_LAST_RAW ? n_st * 80 : c * row[i];
        if (self->arrays[i].len != want) {
            PyErr_Format(PyExc_ValueError, "lane: array %d has %zd bytes, not %zd", i,
                         self->arrays[i].len, want);
            return -1;
        }
    }
    self->out_cap = 64 + self->head_len[0] + self->head_len[1] + self->head_len[2] + entries +
                    self->end_len + 48;
    self->out = PyMem_Malloc((size_t)self->out_cap);
    self->headers = PyMem_Malloc((size_t)(n_st * hsize));
    self->checked = PyMem_Malloc((size_t)size * sizeof(Py_ssize_t));
    self->allowed = PyMem_Malloc((size_t)size * 32);
    if (self->out == NULL || self->headers == NULL || self->checked == NULL ||
        self->allowed == NULL) {
        PyErr_NoMemory();
        return -1;
    }
    memset(self->headers, 0, (size_t)(n_st * hsize));
    return 0;
}

static PyObject *Lane_learn(Lane *self, PyObject *const *args, Py_ssize_t nargs) {
    if (nargs != 2) {
        PyErr_SetString(PyExc_TypeError, "lane.learn takes 2 arguments");
        return NULL;
    }
    Py_buffer b, a;
    if (PyObject_GetBuffer(args[0], &b, PyBUF_SIMPLE) < 0) return NULL;
    if (PyObject_GetBuffer(args[1], &a, PyBUF_SIMPLE) < 0) {
        PyBuffer_Release(&b);
        return NULL;
    }
    if (b.len < self->n_st * self->size || a.len != 32 * self->size) {
        PyBuffer_Release(&b);
        PyBuffer_Release(&a);
        PyErr_SetString(PyExc_ValueError,
                        "lane.learn needs one whole frame and 32 bytes per record byte");
        return NULL;
    }
    for (Py_ssize_t s = 0; s < self->n_st; s++)
        memcpy(self->headers + s * self->hsize, (const char *)b.buf + s * self->size,
               (size_t)self->hsize);
    memcpy(self->allowed, a.buf, (size_t)a.len);
    self->n_checked = 0;
    for (Py_ssize_t i = self->hsize; i < self->size; i++) {
        const unsigned char *set = self->allowed + 32 * i;
        int every = 1;
        for (int j = 0; j < 32 && every; j++) every = set[j] == 0xFF;
        if (!every) self->checked[self->n_checked++] = i;
    }
    self->has_headers = 1;
    PyBuffer_Release(&b);
    PyBuffer_Release(&a);
    Py_RETURN_NONE;
}

/* feed(data, t, next_seq, last_fc, last_ts, ts_epoch, anchor_time, anchor_seq): ``data`` as
 * read, not yet decoded (the decoder holding nothing back)
 * -> (payloads, last_ts, ts_epoch, last_time) | False (a header differs from the learned
 * ones) | None (declined for another reason). last_ts -1: none. */
static PyObject *Lane_feed(Lane *self, PyObject *const *args, Py_ssize_t nargs) {
    if (nargs != 8) {
        PyErr_SetString(PyExc_TypeError, "lane.feed takes 8 arguments");
        return NULL;
    }
    if (!PyBytes_Check(args[0])) {
        PyErr_SetString(PyExc_TypeError, "lane.feed: data must be bytes");
        return NULL;
    }
    const unsigned char *data = (const unsigned char *)PyBytes_AS_STRING(args[0]);
    Py_ssize_t n = PyBytes_GET_SIZE(args[0]);
    double t = PyFloat_AsDouble(args[1]);
    long long next_seq = PyLong_AsLongLong(args[2]);
    long long last_fc = PyLong_AsLongLong(args[3]);
    long long last_ts = PyLong_AsLongLong(args[4]);
    long long epoch = PyLong_AsLongLong(args[5]);
    double anchor_time = PyFloat_AsDouble(args[6]);
    long long anchor_seq = PyLong_AsLongLong(args[7]);
    if (PyErr_Occurred()) return NULL;
    const Py_ssize_t n_st = self->n_st, rec = self->size, width = self->width;
    const Py_ssize_t frame_bytes = n_st * rec;
    if (n == 0 || n % frame_bytes) Py_RETURN_NONE;
    const Py_ssize_t k = n / frame_bytes;
    if (k > MAX_FRAMES) Py_RETURN_NONE;
    if (!self->has_headers) Py_RETURN_FALSE;
    const unsigned char *lost_open = self->arrays[A_LOST_OPEN].buf;
    for (Py_ssize_t s = 0; s < n_st; s++)
        if (lost_open[s]) Py_RETURN_NONE;
    for (Py_ssize_t r = 0; r < k * n_st; r++)
        if (memcmp(data + r * rec, self->headers + (r % n_st) * self->hsize,
                   (size_t)self->hsize)) Py_RETURN_FALSE;
    /* Counters: each frame one after the last (frames._steady_run). */
    for (Py_ssize_t f = 0; f < k; f++) {
        uint64_t want = (uint64_t)(last_fc + f + 1) % WRAP;
        for (Py_ssize_t s = 0; s < n_st; s++)
            if (read_uint(data + (f * n_st + s) * rec + self->fc_off, self->fc_width) != want)
                Py_RETURN_NONE;
    }
    /* Times (frames._steady_times). */
    double time[MAX_FRAMES];
    long long prev = last_ts;
    if (last_ts < 0) {
        if (self->ts_width) Py_RETURN_NONE;
        for (Py_ssize_t f = 0; f < k; f++) {
            time[f] = ((double)f + (double)(next_seq - anchor_seq)) * self->period;
            time[f] += anchor_time;
        }
    } else {
        if (!self->ts_width) Py_RETURN_NONE;
        double p_ms = self->period * 1000.0;
        for (Py_ssize_t f = 0; f < k; f++) {
            long long c = (long long)read_uint(data + f * n_st * rec + self->ts_off,
                                               self->ts_width);
            long long step = (c - prev) % (long long)WRAP;
            if (step < 0) step += (long long)WRAP;
            if (nearbyint((double)step / p_ms) != 1.0) Py_RETURN_NONE;
            if (c < prev) epoch += (long long)WRAP;
            time[f] = (double)(epoch + c) / 1000.0;
            prev = c;
        }
    }
    /* Whole valid records that the decoder would emit as one run (FixedRecordFraming.run):
     * every record matches its pattern (the headers are the learned ones, which did; the
     * other bytes are in their allowed sets), and no record start shows inside the last. */
    for (Py_ssize_t r = 0; r < k * n_st; r++) {
        const unsigned char *p = data + r * rec;
        for (Py_ssize_t c = 0; c < self->n_checked; c++) {
            Py_ssize_t i = self->checked[c];
            if (!(self->allowed[32 * i + (p[i] >> 3)] & (1 << (p[i] & 7)))) Py_RETURN_NONE;
        }
    }
    const char *start = PyBytes_AS_STRING(self->start);
    Py_ssize_t start_len = PyBytes_GET_SIZE(self->start);
    if (memmem(data + n - rec + 1, (size_t)(rec - 1), start, (size_t)start_len)) Py_RETURN_NONE;
    double *last_raw = self->arrays[A_LAST_RAW].buf;
    /* Values: the floats as sent; stale repeats decline (the Python path marks them). */
    double vals[MAX_FRAMES][MAX_STATIONS][MAX_WIDTH];
    for (Py_ssize_t f = 0; f < k; f++)
        for (Py_ssize_t s = 0; s < n_st; s++) {
            const unsigned char *p = data + (f * n_st + s) * rec;
            double *v = vals[f][s];
            int c = 0;
            for (int i = 0; i < self->n_spans; i++)
                for (Py_ssize_t j = 0; j < self->span_count[i]; j++)
                    v[c++] = read_f32(p + self->span_off[i] + 4 * j);
            if (self->stale) {
                int same = 1;
                for (Py_ssize_t i = 0; i < width && same; i++)
                    same = same_bits(v[i], f ? vals[f - 1][s][i]
                                             : last_raw[s * 10 + self->raw_col[i]]);
                if (same) Py_RETURN_NONE;
            }
        }
    /* Entries as published (frames._Fields.convert), then the payloads. */
    double num[MAX_FRAMES][MAX_STATIONS][10];
    PyObject *payloads = PyList_New(k);
    if (payloads == NULL) return NULL;
    for (Py_ssize_t f = 0; f < k; f++) {
        char *w = self->out;
        put(&w, self->head[0], self->head_len[0]);
        put_uint(&w, (unsigned long long)(next_seq + f));
        put(&w, self->head[1], self->head_len[1]);
        char *tt = PyOS_double_to_string(time[f], 'f', 6, 0, NULL);
        if (tt == NULL) goto fail;
        size_t tl = strlen(tt);
        memcpy(w, tt, tl);
        w += tl;
        PyMem_Free(tt);
        put(&w, self->head[2], self->head_len[2]);
        for (Py_ssize_t s = 0; s < n_st; s++) {
            double *v = vals[f][s], *e = num[f][s];
            for (int c = 0; c < 3; c++) e[c] = v[c] * self->scale;
            for (int c = 0; c < 3; c++) e[3 + c] = v[self->euler_at + c];
            if (self->quat_at >= 0)
                for (int c = 0; c < 4; c++) e[6 + c] = v[self->quat_at + c];
            else
                euler_to_quat(e + 3, e + 6);
            put(&w, self->prefix[s], self->prefix_len[s]);
            for (int c = 0; c < 10; c++) {
                if (!put_number(&w, e[c], self->mul[c], self->up[c], self->decimals[c])) {
                    Py_DECREF(payloads);
                    Py_RETURN_NONE;
                }
                if (c == 2 || c == 5)
                    put(&w, self->label[c == 5], self->label_len[c == 5]);
                else
                    *w++ = c == 9 ? ']' : ',';
            }
        }
        put(&w, self->end, self->end_len);
        PyObject *b = PyBytes_FromStringAndSize(self->out, w - self->out);
        if (b == NULL) goto fail;
        PyList_SET_ITEM(payloads, f, b);
    }
    /* Accepted: into the frame store's rows (FrameStore.append), and the last raw values. */
    int64_t *seq = self->arrays[A_SEQ].buf;
    double *stime = self->arrays[A_TIME].buf, *arrival = self->arrays[A_ARRIVAL].buf;
    int8_t *state = self->arrays[A_STATE].buf, *reason = self->arrays[A_REASON].buf;
    double *pos = self->arrays[A_POS].buf, *eul = self->arrays[A_EULER].buf;
    double *quat = self->arrays[A_QUAT].buf;
    int64_t *error = self->arrays[A_ERROR].buf;
    unsigned char *decided = self->arrays[A_DECIDED].buf;
    for (Py_ssize_t f = 0; f < k; f++) {
        Py_ssize_t r = (Py_ssize_t)((next_seq + f) % self->cap);
        seq[r] = next_seq + f;
        stime[r] = time[f];
        arrival[r] = t;
        memset(state + r * n_st, 0, (size_t)n_st);
        memset(reason + r * n_st, 0, (size_t)n_st);
        memset(error + r * n_st, 0, (size_t)n_st * sizeof(int64_t));
        memset(decided + r * n_st, 0, (size_t)n_st);
        for (Py_ssize_t s = 0; s < n_st; s++) {
            double *e = num[f][s];
            memcpy(pos + (r * n_st + s) * 3, e, 3 * sizeof(double));
            memcpy(eul + (r * n_st + s) * 3, e + 3, 3 * sizeof(double));
            memcpy(quat + (r * n_st + s) * 4, e + 6, 4 * sizeof(double));
        }
    }
    for (Py_ssize_t s = 0; s < n_st; s++)
        for (Py_ssize_t i = 0; i < width; i++)
            last_raw[s * 10 + self->raw_col[i]] = vals[k - 1][s][i];
    return Py_BuildValue("NLLd", payloads, last_ts < 0 ? -1LL : prev, epoch, time[k - 1]);
fail:
    Py_DECREF(payloads);
    return NULL;
}

static PyMethodDef Lane_methods[] = {
    {"learn", (PyCFunction)(void (*)(void))Lane_learn, METH_FASTCALL,
     "learn(frame, allowed): the header bytes of each station, from a frame the Python path "
     "judged steady (station numbers in order, no device error), and the allowed values of "
     "each record byte."},
    {"feed", (PyCFunction)(void (*)(void))Lane_feed, METH_FASTCALL,
     "feed(data, t, next_seq, last_fc, last_ts, ts_epoch, anchor_time, anchor_seq)"},
    {NULL, NULL, 0, NULL},
};

static PyTypeObject LaneType = {
    PyVarObject_HEAD_INIT(NULL, 0)
    .tp_name = "mocapd.daemon._lane.Lane",
    .tp_basicsize = sizeof(Lane),
    .tp_flags = Py_TPFLAGS_DEFAULT,
    .tp_doc = "The steady lane of one pipeline (see mocapd/daemon/lane.py).",
    .tp_new = PyType_GenericNew,
    .tp_init = (initproc)Lane_init,
    .tp_dealloc = (destructor)Lane_dealloc,
    .tp_methods = Lane_methods,
};

static struct PyModuleDef lane_module = {
    PyModuleDef_HEAD_INIT, "mocapd.daemon._lane",
    "The daemon's steady state in C (see mocapd/daemon/lane.py).", -1, NULL, NULL, NULL, NULL, NULL,
};

PyMODINIT_FUNC PyInit__lane(void) {
    if (PyType_Ready(&LaneType) < 0) return NULL;
    PyObject *m = PyModule_Create(&lane_module);
    if (m == NULL) return NULL;
    Py_INCREF(&LaneType);
    if (PyModule_AddObject(m, "Lane", (PyObject *)&LaneType) < 0) {
        Py_DECREF(&LaneType);
        Py_DECREF(m);
        return NULL;
    }
    return m;
}
