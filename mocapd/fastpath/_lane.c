/* The steady lane: the daemon's steady state (whole frames, all measured, nothing held) in C.
 *
 * See mocapd/fastpath/lane.py for what it is and when it runs. In short: for one read of whole
 * binary records that the decoder accepted, it does what FrameAssembler._steady_packed,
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
#define N_ARRAYS 14
#define WRAP 4294967296ULL  /* frames.WRAP */
#define LIMIT 1e11       /* wire: 10 ** (_INT_DIGITS + _FIXED) */
#define FIXED 1000000LL  /* wire: numbers as integer counts of 1e-6 */
#define HEAD_ROOM 32     /* bytes a frame's header may grow by through retext (",\"epoch\":N") */
#define MAX_NO_HEADER 8  /* record starts inside a last record remembered as no header */

enum { A_SEQ, A_TIME, A_ARRIVAL, A_STATE, A_REASON, A_POS, A_EULER, A_QUAT, A_ERROR, A_DECIDED,
       A_LOST_OPEN, A_LAST_RAW, A_PREV_RAW, A_THIRD_RAW };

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
    double gate_jump2, gate_cos; /* frames.Gate's wide bounds: a step beyond either declines */
    /* frames.Gate.suspects[GATE_MARGIN]: a step beyond these and as far from the motion
     * extrapolated from the two records before declines (a suspect may be a spike) */
    double suspect_jump2, suspect_past2, suspect_cos, suspect_past_cos;
    /* frames.Gate.spike_suspects[GATE_MARGIN]: below these, a suspect of the smaller bounds
     * above declines only if one flipped bit of one float puts it flip_ratio times closer to
     * its path and within flip_cap2 (squared) or flip_turn_cap (half a turn, radians), from
     * further than flip_floor2 or flip_turn_floor: Gate._flipped_only at GATE_MARGIN;
     * flip_ratio 0: never; against a line that misses m times as much (frames._line), the
     * ratio over m and the caps times m */
    double spike_jump2, spike_past2, spike_cos, spike_past_cos;
    double flip_floor2, flip_turn_floor, flip_cap2, flip_turn_cap, flip_ratio;
    /* Gate.flip_values[GATE_MARGIN]: an orientation value (Euler angle, degrees, wrapped;
     * quaternion component) this far off the line through its two previous values is a
     * suspect too (Gate._values_off); 0: not looked at */
    double flip_euler_sd, flip_quat_sd;
    double scale, period;
    double ts_grid;              /* Judge.grid: a step of the timestamps further than this
                                  * (periods) from one period declines */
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
    const char *start_bytes;
    Py_ssize_t start_len;
    int lent;                    /* a Stream reads the port: the loop thread must not feed */
    /* Learned with the headers: the record bytes the pattern does not allow every value of,
     * and the 256-bit set of the values it allows at each (FixedRecordFraming.allowed_bytes). */
    Py_ssize_t n_checked;
    Py_ssize_t *checked;
    unsigned char *allowed;
    /* Record starts inside a read's last record that the framing judged no header at all
     * (Lane.no_header): where in the record, and the header's bytes there. The decoder does
     * not hold such a record back, so neither do these decline a read; a sensor at rest whose
     * values hold the start bytes sends them in every record. */
    Py_ssize_t no_header_at[MAX_NO_HEADER];
    unsigned char *no_header;    /* MAX_NO_HEADER * hsize bytes */
    int n_no_header, next_no_header;
    Py_buffer arrays[N_ARRAYS];
    int n_held;
    char *out;
    Py_ssize_t out_cap;
    Py_ssize_t head_budget;      /* the longest the three header texts may be (retext) */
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

/* The station's earlier record ``prev`` in the lane's value order, or NULL for ``raw`` (its 10
 * raw columns) in ``buf``. */
static const double *in_order(const Lane *self, const double *prev, const double *raw,
                              double *buf) {
    if (prev != NULL) return prev;
    for (Py_ssize_t i = 0; i < self->width; i++) buf[i] = raw[self->raw_col[i]];
    return buf;
}

static void quat_of(const Lane *self, const double *v, double *q) {
    if (self->quat_at >= 0)
        memcpy(q, v + self->quat_at, 4 * sizeof(double));
    else
        euler_to_quat(v + self->euler_at, q);
}

/* Hamilton product, scalar first (frames._qmul). */
static void qmul(const double *a, const double *b, double *out) {
    out[0] = a[0] * b[0] - a[1] * b[1] - a[2] * b[2] - a[3] * b[3];
    out[1] = a[0] * b[1] + a[1] * b[0] + a[2] * b[3] - a[3] * b[2];
    out[2] = a[0] * b[2] - a[1] * b[3] + a[2] * b[0] + a[3] * b[1];
    out[3] = a[0] * b[3] + a[1] * b[2] - a[2] * b[1] + a[3] * b[0];
}

static double qdot(const double *a, const double *b) {
    return fabs(a[0] * b[0] + a[1] * b[1] + a[2] * b[2] + a[3] * b[3]);
}

/* flips._LIMITS: the largest magnitude a device sends in each raw column. */
static const double FLIP_LIMITS[10] = {INFINITY, INFINITY, INFINITY, 180.0, 90.0, 180.0,
                                       1.0,      1.0,      1.0,      1.0};

/* The record ``v`` with bit ``b`` of its float ``c`` flipped, into ``w`` (width values);
 * 0 where that makes no finite number, or one beyond what a device sends. */
static int flipped(const Lane *self, const double *v, int c, int b, double *w) {
    float f = (float)v[c];
    uint32_t u;
    memcpy(&u, &f, 4);
    u ^= (uint32_t)1 << b;
    memcpy(&f, &u, 4);
    if (!isfinite(f) || fabs((double)f) > FLIP_LIMITS[self->raw_col[c]]) return 0;
    memcpy(w, v, (size_t)self->width * sizeof(double));
    w[c] = (double)f;
    return 1;
}

/* Gate.one_flip_from at GATE_MARGIN for one record: whether one flipped bit of one of its
 * floats puts it flip_ratio times closer to its path (``ref`` the position, ``qref`` the
 * turn), from further than the floors, within the caps; against a path that misses
 * ``misses`` times as much (frames._line), the ratio over that and the caps times it. */
static int flip_closer(const Lane *self, const double *v, const double *ref,
                       const double *qref, double misses) {
    double w[MAX_WIDTH];
    double r = self->flip_ratio / misses;
    double cap2 = self->flip_cap2 * misses * misses;
    double turn_cap = self->flip_turn_cap * misses;
    double dist2 = 0.0;
    for (int c = 0; c < 3; c++) dist2 += (v[c] - ref[c]) * (v[c] - ref[c]);
    if (dist2 > self->flip_floor2) {
        for (int c = 0; c < 3; c++)
            for (int b = 0; b < 32; b++) {
                if (!flipped(self, v, c, b, w)) continue;
                double e2 = 0.0;
                for (int k = 0; k < 3; k++) e2 += (w[k] - ref[k]) * (w[k] - ref[k]);
                if (e2 * r * r <= dist2 && e2 <= cap2) return 1;
            }
    }
    if (self->flip_turn_floor <= 0.0 || isnan(qref[0])) return 0;
    double q[4];
    quat_of(self, v, q);
    double half = acos(fmin(1.0, qdot(q, qref)));
    if (!(half > self->flip_turn_floor)) return 0;
    int lo = self->quat_at >= 0 ? self->quat_at : self->euler_at;
    int n = self->quat_at >= 0 ? 4 : 3;
    for (int c = lo; c < lo + n; c++)
        for (int b = 0; b < 32; b++) {
            if (!flipped(self, v, c, b, w)) continue;
            double qw[4];
            quat_of(self, w, qw);
            double norm = sqrt(qw[0] * qw[0] + qw[1] * qw[1] + qw[2] * qw[2] + qw[3] * qw[3]);
            if (!(norm > 0.0)) continue;
            double h = acos(fmin(1.0, qdot(qw, qref) / norm));
            if (h * r <= half && h <= turn_cap) return 1;
        }
    return 0;
}

/* frames._turn_again: R_prev R_before^T R_prev as a quaternion, into ``qe``. */
static void turn_again(const Lane *self, const double *qp, const double *before, double *qe) {
    double qb[4], step[4];
    quat_of(self, before, qb);
    for (int c = 1; c < 4; c++) qb[c] = -qb[c];
    qmul(qp, qb, step);
    qmul(step, qp, qe);
}

/* frames._line for one value: where the station's values one, two and three frames before
 * (``prev``, ``before``, ``third``) put it, into ``path``, and how many times the
 * two-record extrapolation's miss that misses (NAN path: fewer than two of the three). */
static double line_at(double prev, double before, double third, double *path) {
    *path = 2.0 * prev - before;
    if (!isnan(*path)) {
        if (!isnan(third)) *path = 3.0 * prev - 3.0 * before + third;
        return 1.0;
    }
    if (isnan(before)) {
        *path = 1.5 * prev - 0.5 * third;
        return isnan(*path) ? 1.0 : 1.5;
    }
    *path = 3.0 * before - 2.0 * third;
    return isnan(*path) ? 1.0 : 3.0;
}

/* Gate._moved_off for one record: with flips judged and one of the station's previous two
 * records lost, whether it is further from the line through the other and the third
 * (line_at) than suspect_past2 allows, times as much as that line misses more. */
static int moved_off(const Lane *self, const double *v, const double *prev,
                     const double *before, const double *third) {
    if (!(self->flip_ratio > 0.0) || isnan(third[0]) || !(isnan(prev[0]) || isnan(before[0])))
        return 0;
    double e2 = 0.0, m = 1.0;
    for (int c = 0; c < 3; c++) {
        double path;
        m = line_at(prev[c], before[c], third[c], &path);
        e2 += (v[c] - path) * (v[c] - path);
    }
    return e2 > self->suspect_past2 * m * m;
}

/* Gate._values_off for one record: whether an orientation value is further than the flips'
 * second difference (times how much more the line misses) from the line of the station's
 * values before it (line_at). */
static int values_off(const Lane *self, const double *v, const double *prev,
                      const double *before, const double *third) {
    int quat = self->quat_at >= 0;
    int lo = quat ? self->quat_at : self->euler_at;
    for (int c = lo; c < lo + (quat ? 4 : 3); c++) {
        double path;
        double m = line_at(prev[c], before[c], third[c], &path);
        double e = v[c] - path;
        if (!quat) { /* numpy's (e + 180) % 360 - 180 */
            e += 180.0;
            e = e - 360.0 * floor(e / 360.0) - 180.0;
        }
        if (fabs(e) > (quat ? self->flip_quat_sd : self->flip_euler_sd) * m) return 1;
    }
    return 0;
}

/* frames._turn_line for one record, into ``out``: from its station's quaternions one, two and
 * three frames before (``qp``, ``qb``, ``qt``; NaN: lost), the turn its path takes. */
static void turn_line(const double *qp, const double *qb, const double *qt, double *out) {
    double ct[4] = {qt[0], -qt[1], -qt[2], -qt[3]}, step[4];
    if (!isnan(qp[0]) && !isnan(qb[0])) {
        double cb[4] = {qb[0], -qb[1], -qb[2], -qb[3]}, last[4];
        qmul(qp, cb, last);
        if (!isnan(qt[0])) { /* the turn's own change, once more */
            double since[4], change[4];
            qmul(qb, ct, since);
            for (int c = 1; c < 4; c++) since[c] = -since[c];
            qmul(last, since, change);
            qmul(change, last, step);
        } else {
            memcpy(step, last, sizeof step);
        }
        qmul(step, qp, out);
    } else if (!isnan(qp[0])) { /* the square root of the two frames' turn, scalar part >= 0 */
        qmul(qp, ct, step);
        double sign = step[0] < 0.0 ? -1.0 : 1.0;
        for (int c = 0; c < 4; c++) step[c] *= sign;
        step[0] += 1.0;
        double n = sqrt(step[0] * step[0] + step[1] * step[1] + step[2] * step[2] +
                        step[3] * step[3]);
        for (int c = 0; c < 4; c++) step[c] /= n;
        qmul(step, qp, out);
    } else {
        double once[4];
        qmul(qb, ct, step);
        qmul(step, qb, once);
        qmul(step, once, out);
    }
}

/* frames.Gate.declines for one record's values ``v`` (in the lane's value order) against the
 * station's records one, two and three frames before: ``prev`` / ``before`` / ``third`` in the
 * same order, or NULL for their raw columns ``raw_prev`` / ``raw_before`` / ``raw_third``
 * (last_raw, prev_raw, third_raw). A NaN in ``prev`` compares false: not judged by the step,
 * as in Python; a NaN in ``before`` only leaves the step to decide, as in Python; a flip is
 * judged by the line through two of the three. */
static int gate_beyond(const Lane *self, const double *v, const double *prev,
                       const double *before, const double *third, const double *raw_prev,
                       const double *raw_before, const double *raw_third) {
    double pb[MAX_WIDTH], bb[MAX_WIDTH], tb[MAX_WIDTH];
    prev = in_order(self, prev, raw_prev, pb);
    before = in_order(self, before, raw_before, bb);
    third = in_order(self, third, raw_third, tb);
    if (isnan(prev[0]) && !isnan(before[0])) { /* Gate._across: the record between lost */
        double d2b = 0.0;
        for (int c = 0; c < 3; c++) d2b += (v[c] - before[c]) * (v[c] - before[c]);
        if (d2b > 4.0 * self->spike_jump2) return 1;
        if (self->spike_cos > -1.0) {
            double q[4], qb[4];
            quat_of(self, v, q);
            quat_of(self, before, qb);
            if (qdot(q, qb) < 2.0 * self->spike_cos * self->spike_cos - 1.0) return 1;
        }
        /* Gate._flipped_only by the line through the records two and three frames before */
        if (!moved_off(self, v, prev, before, third) &&
            !(self->flip_euler_sd > 0.0 && values_off(self, v, prev, before, third)))
            return 0;
        if (self->flip_ratio <= 0.0) return 1;
        double ref[3], qb[4], qt[4], qe[4], none[4] = {NAN, NAN, NAN, NAN};
        for (int c = 0; c < 3; c++) ref[c] = 3.0 * before[c] - 2.0 * third[c];
        quat_of(self, before, qb);
        quat_of(self, third, qt);
        turn_line(none, qb, qt, qe);
        return flip_closer(self, v, ref, qe, 3.0);
    }
    double d2 = 0.0, e2 = 0.0; /* e2: only where a step is beyond the suspects' (else 0) */
    for (int c = 0; c < 3; c++) d2 += (v[c] - prev[c]) * (v[c] - prev[c]);
    if (d2 > self->gate_jump2) return 1;
    int sus = 0;
    if (d2 > self->suspect_jump2) {
        for (int c = 0; c < 3; c++) {
            double e = v[c] - 2.0 * prev[c] + before[c];
            e2 += e * e;
        }
        sus = e2 > self->suspect_past2 ||
              (isnan(e2) && (d2 > self->spike_jump2 || moved_off(self, v, prev, before, third)));
    }
    double q[4] = {NAN, NAN, NAN, NAN}, qp[4] = {NAN, NAN, NAN, NAN};
    double qe[4] = {NAN, NAN, NAN, NAN}, dot = NAN;
    if (self->gate_cos > -1.0 || self->suspect_cos > -1.0 || self->flip_turn_floor > 0.0) {
        quat_of(self, v, q);
        quat_of(self, prev, qp);
        dot = qdot(q, qp);
        if (dot < self->gate_cos) return 1;
        if (dot < self->suspect_cos) {
            turn_again(self, qp, before, qe);
            if (!(qdot(q, qe) >= self->suspect_past_cos)) sus = 1;
        }
    }
    if (!sus && self->flip_euler_sd > 0.0) sus = values_off(self, v, prev, before, third);
    if (!sus) return 0;
    if (self->flip_ratio <= 0.0) return 1;
    /* Gate._flipped_only: a suspect of the spike bounds, or one flipped bit from its path */
    if (d2 > self->spike_jump2 && !(e2 <= self->spike_past2)) return 1;
    /* (dot below spike_cos is below suspect_cos too: qe was made) */
    if (dot < self->spike_cos && !(qdot(q, qe) >= self->spike_past_cos)) return 1;
    double ref[3];
    double m = 1.0;
    for (int c = 0; c < 3; c++) m = line_at(prev[c], before[c], third[c], &ref[c]);
    if (isnan(before[0]) && isnan(ref[0])) { /* only the record before: back at it */
        memcpy(ref, prev, sizeof ref);
        memcpy(qe, qp, sizeof qe);
    } else if (self->flip_turn_floor > 0.0) {
        double qb[4], qt[4];
        quat_of(self, before, qb);
        quat_of(self, third, qt);
        turn_line(qp, qb, qt, qe);
    }
    return flip_closer(self, v, ref, qe, m);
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

/* A time as Python's '%.6f' prints it: the exact binary value, rounded to six decimals.
 * rint(t * 1e6) is that rounding unless the product lands within an ulp of a half (it is
 * within half an ulp of the exact product, so it is then on the same side of the half), and
 * below 1e8 s its ulp is under 0.02: snprintf (correctly rounded too) prints the rest. */
static void put_time(char **w, double t) {
    double y = t * 1e6;
    if (t >= 0 && t < 1e8 && fabs(y - floor(y) - 0.5) > 0.03) {
        long long n = (long long)rint(y);
        put_uint(w, (unsigned long long)(n / FIXED));
        unsigned frac = (unsigned)(n % FIXED);
        char *p = *w;
        *p++ = '.';
        memcpy(p, DIGIT_PAIRS + 2 * (frac / 10000), 2);
        memcpy(p + 2, DIGIT_PAIRS + 2 * (frac / 100 % 100), 2);
        memcpy(p + 4, DIGIT_PAIRS + 2 * (frac % 100), 2);
        *w = p + 6;
        return;
    }
    *w += snprintf(*w, 48, "%.6f", t); /* the C locale's decimal point, as Python's */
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
    PyMem_Free(self->no_header);
    Py_TYPE(self)->tp_free((PyObject *)self);
}

/* Lane(record, values, ints, numbers, texts, arrays): see lane.py's SteadyLane.build. */
static int Lane_init(Lane *self, PyObject *args, PyObject *kw) {
    PyObject *spans, *cols, *texts, *arrays, *start;
    Py_ssize_t size, hsize, n_st, ts_off, fc_off;
    int ts_width, fc_width, stale, euler_at, quat_at, pos_dec, euler_dec, quat_dec;
    double scale, period, gate_jump2 = INFINITY, gate_cos = -1.0, suspect_jump2 = INFINITY,
           suspect_past2 = INFINITY, suspect_cos = -1.0, suspect_past_cos = -1.0,
           spike_jump2 = INFINITY, spike_past2 = INFINITY, spike_cos = -1.0,
           spike_past_cos = -1.0, flip_floor2 = INFINITY, flip_turn_floor = 0.0,
           flip_cap2 = 0.0, flip_turn_cap = 0.0, flip_ratio = 0.0, flip_euler_sd = 0.0,
           flip_quat_sd = 0.0, ts_grid = 0.0;
    static char *names[] = {"size", "header_size", "stations", "spans", "columns", "euler_at",
                            "quat_at", "timestamp", "timestamp_width", "frame_count",
                            "frame_count_width", "stale", "scale", "period", "position_decimals",
                            "euler_decimals", "quat_decimals", "texts", "arrays", "start",
                            "gate_jump2", "gate_cos", "suspect_jump2", "suspect_past2",
                            "suspect_cos", "suspect_past_cos", "spike_jump2", "spike_past2",
                            "spike_cos", "spike_past_cos", "flip_floor2", "flip_turn_floor",
                            "flip_cap2", "flip_turn_cap", "flip_ratio", "flip_euler_sd",
                            "flip_quat_sd", "timestamp_grid", NULL};
    if (!PyArg_ParseTupleAndKeywords(args, kw, "nnnO!O!iininipddiiiO!O!O!|dddddddddddddddddd", names, &size,
                                     &hsize, &n_st, &PyTuple_Type, &spans, &PyTuple_Type, &cols,
                                     &euler_at, &quat_at, &ts_off, &ts_width, &fc_off, &fc_width,
                                     &stale, &scale, &period, &pos_dec, &euler_dec, &quat_dec,
                                     &PyTuple_Type, &texts, &PyTuple_Type, &arrays,
                                     &PyBytes_Type, &start, &gate_jump2, &gate_cos,
                                     &suspect_jump2, &suspect_past2, &suspect_cos,
                                     &suspect_past_cos, &spike_jump2, &spike_past2, &spike_cos,
                                     &spike_past_cos, &flip_floor2, &flip_turn_floor,
                                     &flip_cap2, &flip_turn_cap, &flip_ratio, &flip_euler_sd,
                                     &flip_quat_sd, &ts_grid))
        return -1;
    self->gate_jump2 = gate_jump2;
    self->gate_cos = gate_cos;
    self->suspect_jump2 = suspect_jump2;
    self->suspect_past2 = suspect_past2;
    self->suspect_cos = suspect_cos;
    self->suspect_past_cos = suspect_past_cos;
    self->spike_jump2 = spike_jump2;
    self->spike_past2 = spike_past2;
    self->spike_cos = spike_cos;
    self->spike_past_cos = spike_past_cos;
    self->flip_floor2 = flip_floor2;
    self->flip_turn_floor = flip_turn_floor;
    self->flip_cap2 = flip_cap2;
    self->flip_euler_sd = flip_euler_sd;
    self->flip_quat_sd = flip_quat_sd;
    self->flip_turn_cap = flip_turn_cap;
    self->flip_ratio = flip_ratio;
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
    self->ts_grid = ts_grid;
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
    self->start_bytes = PyBytes_AS_STRING(start);
    self->start_len = PyBytes_GET_SIZE(start);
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
                                                    n_st * 32, n_st * 8, n_st, 0, 0, 0};
    for (int i = 0; i < N_ARRAYS; i++) {
        Py_ssize_t want = i == A_LOST_OPEN                       ? n_st
                          : i == A_LAST_RAW || i == A_PREV_RAW || i == A_THIRD_RAW ? n_st * 80
                                                               : c * row[i];
        if (self->arrays[i].len != want) {
            PyErr_Format(PyExc_ValueError, "lane: array %d has %zd bytes, not %zd", i,
                         self->arrays[i].len, want);
            return -1;
        }
    }
    self->head_budget = self->head_len[0] + self->head_len[1] + self->head_len[2] + HEAD_ROOM;
    self->out_cap = MAX_FRAMES * (64 + self->head_budget + entries + self->end_len + 48);
    self->out = PyMem_Malloc((size_t)self->out_cap);
    self->headers = PyMem_Malloc((size_t)(n_st * hsize));
    self->checked = PyMem_Malloc((size_t)size * sizeof(Py_ssize_t));
    self->allowed = PyMem_Malloc((size_t)size * 32);
    self->no_header = PyMem_Malloc((size_t)(MAX_NO_HEADER * hsize));
    if (self->out == NULL || self->headers == NULL || self->checked == NULL ||
        self->allowed == NULL || self->no_header == NULL) {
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

/* The payloads ``out`` holds, one bytes object each (``ends``: as lane_take leaves them). */
static PyObject *payload_list(const char *out, const Py_ssize_t *ends, Py_ssize_t k) {
    PyObject *payloads = PyList_New(k);
    if (payloads == NULL) return NULL;
    for (Py_ssize_t f = 0; f < k; f++) {
        Py_ssize_t a = f ? ends[f - 1] : 0;
        PyObject *b = PyBytes_FromStringAndSize(out + a, ends[f] - a);
        if (b == NULL) {
            Py_DECREF(payloads);
            return NULL;
        }
        PyList_SET_ITEM(payloads, f, b);
    }
    return payloads;
}

/* The assembler's state that a steady read reads and moves on (FrameAssembler.next_seq,
 * last_fc, last_ts, ts_epoch, anchor_time, anchor_seq; last_time is only written). */
typedef struct {
    long long next_seq, last_fc, last_ts, epoch, anchor_seq;
    double anchor_time, last_time;
} LaneState;

enum { TAKE_START = -2, TAKE_HEADERS = -1, TAKE_DECLINED = 0 };

/* The next record start inside the record at ``rec`` at or after offset ``from`` (-1: none):
 * the positions FixedRecordFraming.inner_records searches. */
static Py_ssize_t start_inside(const Lane *self, const unsigned char *rec, Py_ssize_t from) {
    if (from >= self->size) return -1;
    const unsigned char *hit = memmem(rec + from, (size_t)(self->size - from), self->start_bytes,
                                      (size_t)self->start_len);
    return hit == NULL ? -1 : hit - rec;
}

/* Whether the record start at offset ``at`` of ``rec`` is one Lane.no_header remembered: the
 * same place, the same header bytes (a header is judged by its own bytes alone). */
static int known_no_header(const Lane *self, const unsigned char *rec, Py_ssize_t at) {
    if (at + self->hsize > self->size) return 0; /* its header is not all in: undecided */
    for (int j = 0; j < self->n_no_header; j++)
        if (self->no_header_at[j] == at &&
            !memcmp(self->no_header + j * self->hsize, rec + at, (size_t)self->hsize))
            return 1;
    return 0;
}

/* The results handed to Python are struct sequences (named tuples of C): a field is read by
 * its name on the Python side, never by its place (lane.py, stream.py). */
static PyTypeObject TakenType, SettledType, LaneAfterType, DeclinedType, UnsentType;

static PyStructSequence_Field taken_fields[] = {
    {"payloads", "the frames' payloads, in seq order"},
    {"last_ts", "the last frame's device timestamp (-1: none)"},
    {"ts_epoch", "multiples of 2**32 ms the device clock has wrapped"},
    {"last_time", "the last frame's time (s)"},
    {NULL, NULL}};
static PyStructSequence_Desc taken_desc = {"mocapd.fastpath._lane.Taken",
                                           "Lane.feed(): the frames it took.", taken_fields, 4};

static PyStructSequence_Field lane_after_fields[] = {
    {"next_seq", NULL}, {"last_fc", NULL}, {"last_ts", "-1: none"}, {"ts_epoch", NULL},
    {"last_time", NULL}, {NULL, NULL}};
static PyStructSequence_Desc lane_after_desc = {
    "mocapd.fastpath._lane.LaneAfter",
    "The assembler's state the reader thread left (FrameAssembler's names).", lane_after_fields,
    5};

static PyStructSequence_Field declined_fields[] = {
    {"data", "the read"}, {"t", "when it was read"}, {NULL, NULL}};
static PyStructSequence_Desc declined_desc = {
    "mocapd.fastpath._lane.Declined", "A read the lane declined: the Python path's.",
    declined_fields, 2};

static PyStructSequence_Field unsent_fields[] = {
    {"packets", "the PUBLISH packets of the read (empty: not built, see written)"},
    {"written", "bytes of packets the socket took (0: none of the frames went out)"},
    {"payloads", "the frames' payloads"},
    {"t", "when the read was read"},
    {NULL, NULL}};
static PyStructSequence_Desc unsent_desc = {
    "mocapd.fastpath._lane.Unsent", "A write the socket took only in part.", unsent_fields, 4};

static PyStructSequence_Field settled_fields[] = {
    {"reason", "why the thread parked (stream.Park)"},
    {"error", "errno of a failed read or poll"},
    {"frames", "frames the lane took"},
    {"sent", "frames whose packets the socket took whole"},
    {"bytes_read", NULL},
    {"last_read", "time of the last read (0: none)"},
    {"latencies", "seconds from read to written, per read"},
    {"next_ping", "the watchdog's next ping"},
    {"lane", "LaneAfter"},
    {"declined", "Declined | None"},
    {"unsent", "Unsent | None"},
    {NULL, NULL}};
static PyStructSequence_Desc settled_desc = {
    "mocapd.fastpath._lane.Settled", "Stream.settle(): the results of a grant.",
    settled_fields, 11};

/* A struct sequence of type ``type`` from ``n`` new references (stolen; NULL: fails). */
static PyObject *named(PyTypeObject *type, Py_ssize_t n, PyObject **items) {
    PyObject *r = NULL;
    for (Py_ssize_t i = 0; i < n; i++)
        if (items[i] == NULL) goto fail;
    r = PyStructSequence_New(type);
    if (r == NULL) goto fail;
    for (Py_ssize_t i = 0; i < n; i++) PyStructSequence_SET_ITEM(r, i, items[i]);
    return r;
fail:
    for (Py_ssize_t i = 0; i < n; i++) Py_XDECREF(items[i]);
    return NULL;
}

/* The LaneState a caller passes (lane.LaneState: next_seq, last_fc, last_ts, ts_epoch,
 * anchor_time, anchor_seq). */
static int parse_state(PyObject *o, void *st);

/* The steady lane on one read: ``data`` as read, not yet decoded (the decoder holding nothing
 * back). Returns the number of frames taken, after writing their payloads one after the other
 * into ``out`` (``ends[f]``: where frame f's ends), their rows into the frame store and moving
 * ``st`` on; or TAKE_HEADERS (a header differs from the learned ones), TAKE_START (the read
 * passed every other check, but a record start shows inside its last record that
 * Lane.no_header has not been told of) or TAKE_DECLINED (any other reason), having changed
 * nothing. Touches no Python object, so the reader thread
 * (Stream) runs it without the GIL. */
static Py_ssize_t lane_take(Lane *self, const unsigned char *data, Py_ssize_t n, double t,
                            LaneState *st, char *out, Py_ssize_t *ends) {
    const Py_ssize_t n_st = self->n_st, rec = self->size, width = self->width;
    const Py_ssize_t frame_bytes = n_st * rec;
    if (n == 0 || n % frame_bytes) return TAKE_DECLINED;
    const Py_ssize_t k = n / frame_bytes;
    if (k > MAX_FRAMES) return TAKE_DECLINED;
    if (!self->has_headers) return TAKE_HEADERS;
    const unsigned char *lost_open = self->arrays[A_LOST_OPEN].buf;
    for (Py_ssize_t s = 0; s < n_st; s++)
        if (lost_open[s]) return TAKE_DECLINED;
    for (Py_ssize_t r = 0; r < k * n_st; r++)
        if (memcmp(data + r * rec, self->headers + (r % n_st) * self->hsize,
                   (size_t)self->hsize)) return TAKE_HEADERS;
    const long long next_seq = st->next_seq, last_ts = st->last_ts;
    long long epoch = st->epoch;
    /* Counters: each frame one after the last (frames._steady_packed). */
    for (Py_ssize_t f = 0; f < k; f++) {
        uint64_t want = (uint64_t)(st->last_fc + f + 1) % WRAP;
        for (Py_ssize_t s = 0; s < n_st; s++)
            if (read_uint(data + (f * n_st + s) * rec + self->fc_off, self->fc_width) != want)
                return TAKE_DECLINED;
    }
    /* Times (frames._steady_times). */
    double time[MAX_FRAMES];
    long long prev = last_ts;
    if (last_ts < 0) {
        if (self->ts_width) return TAKE_DECLINED;
        for (Py_ssize_t f = 0; f < k; f++) {
            time[f] = ((double)f + (double)(next_seq - st->anchor_seq)) * self->period;
            time[f] += st->anchor_time;
        }
    } else {
        if (!self->ts_width) return TAKE_DECLINED;
        double p_ms = self->period * 1000.0;
        for (Py_ssize_t f = 0; f < k; f++) {
            long long c = (long long)read_uint(data + f * n_st * rec + self->ts_off,
                                               self->ts_width);
            long long step = (c - prev) % (long long)WRAP;
            if (step < 0) step += (long long)WRAP;
            if (fabs((double)step / p_ms - 1.0) > self->ts_grid) return TAKE_DECLINED;
            if (c < prev) epoch += (long long)WRAP;
            time[f] = (double)(epoch + c) / 1000.0;
            prev = c;
        }
    }
    for (Py_ssize_t f = 0; f < k; f++)  /* printed in at most 24 characters */
        if (!(fabs(time[f]) < 1e15)) return TAKE_DECLINED;
    /* Whole valid records that the decoder would emit as one run (FixedRecordFraming.run):
     * every record matches its pattern (the headers are the learned ones, which did; the
     * other bytes are in their allowed sets); record starts inside the last, last of all. */
    for (Py_ssize_t r = 0; r < k * n_st; r++) {
        const unsigned char *p = data + r * rec;
        for (Py_ssize_t c = 0; c < self->n_checked; c++) {
            Py_ssize_t i = self->checked[c];
            if (!(self->allowed[32 * i + (p[i] >> 3)] & (1 << (p[i] & 7)))) return TAKE_DECLINED;
        }
    }
    double *last_raw = self->arrays[A_LAST_RAW].buf, *prev_raw = self->arrays[A_PREV_RAW].buf;
    double *third_raw = self->arrays[A_THIRD_RAW].buf;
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
            if (gate_beyond(self, v, f ? vals[f - 1][s] : NULL, f > 1 ? vals[f - 2][s] : NULL,
                            f > 2 ? vals[f - 3][s] : NULL, last_raw + s * 10,
                            (f ? last_raw : prev_raw) + s * 10,
                            (f > 1 ? last_raw : f ? prev_raw : third_raw) + s * 10))
                return TAKE_DECLINED;
            if (self->stale) {
                int same = 1;
                for (Py_ssize_t i = 0; i < width && same; i++)
                    same = same_bits(v[i], f ? vals[f - 1][s][i]
                                             : last_raw[s * 10 + self->raw_col[i]]);
                if (same) return TAKE_DECLINED;
            }
        }
    /* Entries as published (frames._Fields.convert), then the payloads. */
    double num[MAX_FRAMES][MAX_STATIONS][10];
    char *w = out;
    for (Py_ssize_t f = 0; f < k; f++) {
        put(&w, self->head[0], self->head_len[0]);
        put_uint(&w, (unsigned long long)(next_seq + f));
        put(&w, self->head[1], self->head_len[1]);
        put_time(&w, time[f]);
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
                if (!put_number(&w, e[c], self->mul[c], self->up[c], self->decimals[c]))
                    return TAKE_DECLINED;
                if (c == 2 || c == 5)
                    put(&w, self->label[c == 5], self->label_len[c == 5]);
                else
                    *w++ = c == 9 ? ']' : ',';
            }
        }
        put(&w, self->end, self->end_len);
        ends[f] = w - out;
    }
    /* A record start inside the last record: the decoder holds that record back unless the
     * start is no header (FixedRecordFraming.run), which only the framing judges (lane.py). */
    const unsigned char *last_rec = data + n - rec;
    for (Py_ssize_t at = start_inside(self, last_rec, 1); at >= 0;
         at = start_inside(self, last_rec, at + 1))
        if (!known_no_header(self, last_rec, at)) return TAKE_START;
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
        for (Py_ssize_t i = 0; i < width; i++) {
            double *l = last_raw + s * 10 + self->raw_col[i];
            double *b = prev_raw + s * 10 + self->raw_col[i];
            third_raw[s * 10 + self->raw_col[i]] = k > 2 ? vals[k - 3][s][i] : k > 1 ? *l : *b;
            *b = k > 1 ? vals[k - 2][s][i] : *l;
            *l = vals[k - 1][s][i];
        }
    /* FrameAssembler.steady_advance, for the next read's checks. */
    st->next_seq += k;
    st->last_fc = (long long)((uint64_t)(st->last_fc + k) % WRAP);
    st->last_ts = last_ts < 0 ? -1 : prev;
    st->epoch = epoch;
    st->last_time = time[k - 1];
    return k;
}

static int parse_state(PyObject *o, void *out) {
    LaneState *st = out;
    return PyArg_ParseTuple(o, "LLLLdL;a LaneState", &st->next_seq, &st->last_fc, &st->last_ts,
                            &st->epoch, &st->anchor_time, &st->anchor_seq);
}

/* feed(data, t, state: LaneState) -> Taken | False (a header differs from the learned ones)
 * | True (only record starts inside the last record stood in the way: see no_header) | None
 * (declined for another reason). */
static PyObject *Lane_feed(Lane *self, PyObject *const *args, Py_ssize_t nargs) {
    if (nargs != 3) {
        PyErr_SetString(PyExc_TypeError, "lane.feed takes 3 arguments");
        return NULL;
    }
    if (!PyBytes_Check(args[0])) {
        PyErr_SetString(PyExc_TypeError, "lane.feed: data must be bytes");
        return NULL;
    }
    if (self->lent) {
        PyErr_SetString(PyExc_RuntimeError, "lane.feed while the reader thread streams");
        return NULL;
    }
    LaneState st;
    double t = PyFloat_AsDouble(args[1]);
    if (PyErr_Occurred() || !parse_state(args[2], &st)) return NULL;
    Py_ssize_t ends[MAX_FRAMES];
    Py_ssize_t k = lane_take(self, (const unsigned char *)PyBytes_AS_STRING(args[0]),
                             PyBytes_GET_SIZE(args[0]), t, &st, self->out, ends);
    if (k == TAKE_HEADERS) Py_RETURN_FALSE;
    if (k == TAKE_START) Py_RETURN_TRUE;
    if (k == TAKE_DECLINED) Py_RETURN_NONE;
    PyObject *items[4] = {payload_list(self->out, ends, k), PyLong_FromLongLong(st.last_ts),
                          PyLong_FromLongLong(st.epoch), PyFloat_FromDouble(st.last_time)};
    return named(&TakenType, 4, items);
}

/* retext(texts): new header texts (a frame's epoch changed), the rest as they were: the
 * same tuple layout as at construction, headers at most HEAD_ROOM bytes longer in all. */
static PyObject *Lane_retext(Lane *self, PyObject *texts) {
    if (!PyTuple_Check(texts) || PyTuple_GET_SIZE(texts) != 6 + self->n_st) {
        PyErr_SetString(PyExc_TypeError, "retext: the texts tuple of the constructor");
        return NULL;
    }
    if (self->lent) {
        PyErr_SetString(PyExc_RuntimeError, "retext: the lane is lent to a reader thread");
        return NULL;
    }
    const char *head[3];
    Py_ssize_t len[3], total = 0;
    for (int i = 0; i < 3; i++) {
        if (text_at(texts, i, &head[i], &len[i]) < 0) return NULL;
        total += len[i];
    }
    for (Py_ssize_t i = 3; i < PyTuple_GET_SIZE(texts); i++) {
        PyObject *old = PyTuple_GET_ITEM(self->texts, i), *now = PyTuple_GET_ITEM(texts, i);
        if (!PyBytes_Check(now) || PyBytes_GET_SIZE(now) != PyBytes_GET_SIZE(old) ||
            memcmp(PyBytes_AS_STRING(now), PyBytes_AS_STRING(old), (size_t)PyBytes_GET_SIZE(old))) {
            PyErr_SetString(PyExc_ValueError, "retext: only the header texts may change");
            return NULL;
        }
    }
    if (total > self->head_budget) {
        PyErr_SetString(PyExc_ValueError, "retext: header texts too long");
        return NULL;
    }
    Py_INCREF(texts);
    Py_SETREF(self->texts, texts);
    for (int i = 0; i < 3; i++) {
        self->head[i] = head[i];
        self->head_len[i] = len[i];
    }
    /* The other pointers point into equal bytes of the old tuple, which is gone: re-point. */
    for (int i = 0; i < 2; i++) text_at(texts, 3 + i, &self->label[i], &self->label_len[i]);
    text_at(texts, 5, &self->end, &self->end_len);
    for (Py_ssize_t st = 0; st < self->n_st; st++)
        text_at(texts, 6 + st, &self->prefix[st], &self->prefix_len[st]);
    Py_RETURN_NONE;
}

/* no_header(data): the record starts inside the last record of ``data`` are no header (the
 * framing judged them: lane.py); a later read with the same header bytes at the same place is
 * not declined for them. The oldest remembered start makes room for a new one. */
static PyObject *Lane_no_header(Lane *self, PyObject *data) {
    if (!PyBytes_Check(data) || PyBytes_GET_SIZE(data) < self->size) {
        PyErr_SetString(PyExc_TypeError, "no_header: a read of whole records (bytes)");
        return NULL;
    }
    if (self->lent) {
        PyErr_SetString(PyExc_RuntimeError, "no_header: the lane is lent to a reader thread");
        return NULL;
    }
    const unsigned char *rec =
        (const unsigned char *)PyBytes_AS_STRING(data) + PyBytes_GET_SIZE(data) - self->size;
    for (Py_ssize_t at = start_inside(self, rec, 1); at >= 0; at = start_inside(self, rec, at + 1)) {
        if (at + self->hsize > self->size || known_no_header(self, rec, at)) continue;
        int j = self->n_no_header < MAX_NO_HEADER ? self->n_no_header++ : self->next_no_header;
        self->next_no_header = (j + 1) % MAX_NO_HEADER;
        self->no_header_at[j] = at;
        memcpy(self->no_header + j * self->hsize, rec + at, (size_t)self->hsize);
    }
    Py_RETURN_NONE;
}

static PyMethodDef Lane_methods[] = {
    {"no_header", (PyCFunction)Lane_no_header, METH_O,
     "no_header(data): the record starts inside the last record of data, which the framing "
     "judged no header, do not decline a read from now on."},
    {"retext", (PyCFunction)Lane_retext, METH_O,
     "retext(texts): the steady texts again with new header texts (a new epoch)."},
    {"learn", (PyCFunction)(void (*)(void))Lane_learn, METH_FASTCALL,
     "learn(frame, allowed): the header bytes of each station, from a frame the Python path "
     "judged steady (station numbers in order, no device error), and the allowed values of "
     "each record byte."},
    {"feed", (PyCFunction)(void (*)(void))Lane_feed, METH_FASTCALL,
     "feed(data, t, state: LaneState) -> Taken | False | None"},
    {NULL, NULL, 0, NULL},
};

static PyTypeObject LaneType = {
    PyVarObject_HEAD_INIT(NULL, 0)
    .tp_name = "mocapd.fastpath._lane.Lane",
    .tp_basicsize = sizeof(Lane),
    .tp_flags = Py_TPFLAGS_DEFAULT,
    .tp_doc = "The steady lane of one pipeline (see mocapd/fastpath/lane.py).",
    .tp_new = PyType_GenericNew,
    .tp_init = (initproc)Lane_init,
    .tp_dealloc = (destructor)Lane_dealloc,
    .tp_methods = Lane_methods,
};

/* ---- The reader thread ------------------------------------------------------------------
 *
 * See mocapd/fastpath/stream.py. While the loop thread has lent it the port and the MQTT socket
 * (grant), the thread waits for the port, reads it, runs lane_take on the read and writes the
 * frames' PUBLISH packets into the socket: no event loop, no Python, no GIL for a steady
 * frame. Anything else parks it (park_*), with what the loop thread must finish: a read the
 * lane declined, packets the socket did not take whole, a read error. The loop thread then
 * takes the results (settle) and the port back. It also parks at every heartbeat, so that the
 * Python side's counters, silence check and MQTT keep-alive are never older than that.
 */

#include <errno.h>
#include <fcntl.h>
#include <poll.h>
#include <pthread.h>
#include <signal.h>
#include <sys/eventfd.h>
#include <sys/socket.h>
#include <time.h>
#include <unistd.h>

#define READ_MAX 65536
#define MAX_LATENCIES 8192

enum { PARK_NONE, PARK_PAUSED, PARK_HEARTBEAT, PARK_DECLINED, PARK_UNSENT, PARK_READ_ERROR,
       PARK_EOF, PARK_POLL_ERROR };

typedef struct {
    PyObject_HEAD
    Lane *lane;
    int port_fd, ctl_fd, wake_fd; /* ctl: the loop asks to park; wake: the thread parked */
    pthread_t thread;
    int started;
    pthread_mutex_t mu;
    pthread_cond_t cv;
    int granted, parked, quit;    /* under mu */
    /* The grant (set by the loop thread, then only the reader's until it parks). */
    int sock_fd;                  /* a dup of the MQTT socket: ours until settle closes it */
    char topic_head[65600];
    Py_ssize_t topic_head_len;
    char *fixed;                  /* mqtt_frames.fixed_headers(): 3 bytes per remaining length */
    int notify_fd;
    double watchdog_s, next_ping, heartbeat_s, granted_at;
    LaneState st;
    /* Results since the grant. */
    long long frames, sent;
    unsigned long long bytes_read;
    double last_read;
    double latencies[MAX_LATENCIES];
    Py_ssize_t n_latencies;
    int reason, error;
    unsigned char *buf;           /* the read */
    Py_ssize_t buf_len;
    double buf_t;
    char *texts, *packets;        /* payloads, then PUBLISH packets of one read */
    Py_ssize_t ends[MAX_FRAMES], k_unsent, packets_len, packets_done;
} Stream;

static double monotonic_s(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts); /* time.monotonic() */
    return (double)ts.tv_sec + (double)ts.tv_nsec * 1e-9;
}

#define FIXED_HEADERS_UP_TO 16383 /* mqtt_frames.FIXED_HEADERS_UP_TO */

/* The PUBLISH packets of the payloads in self->texts: the fixed header that Python computed
 * for the packet's length (mqtt_frames.fixed_headers: the framing is written there, once),
 * the topic head, the payload. -1: a packet longer than the table (Python frames it). */
static Py_ssize_t build_packets(Stream *self, Py_ssize_t k) {
    char *w = self->packets;
    for (Py_ssize_t f = 0; f < k; f++) {
        Py_ssize_t a = f ? self->ends[f - 1] : 0, len = self->ends[f] - a;
        Py_ssize_t remaining = self->topic_head_len + len;
        if (remaining > FIXED_HEADERS_UP_TO) return -1;
        put(&w, self->fixed + 3 * remaining, remaining < 0x80 ? 2 : 3);
        put(&w, self->topic_head, self->topic_head_len);
        put(&w, self->texts + a, len);
    }
    return w - self->packets;
}

static void ping_watchdog(Stream *self, double now) {
    if (self->notify_fd >= 0 && self->watchdog_s > 0 && now >= self->next_ping) {
        self->next_ping = now + self->watchdog_s;
        (void)send(self->notify_fd, "WATCHDOG=1", 10, MSG_DONTWAIT | MSG_NOSIGNAL);
    }
}

/* One grant: stream until something parks it; returns the reason. */
static int stream_granted(Stream *self) {
    Lane *lane = self->lane;
    for (;;) {
        double now = monotonic_s();
        double left = self->granted_at + self->heartbeat_s - now;
        if (left <= 0) return PARK_HEARTBEAT;
        struct pollfd p[2] = {{self->port_fd, POLLIN, 0}, {self->ctl_fd, POLLIN, 0}};
        int r = poll(p, 2, (int)(left * 1000.0) + 1);
        if (r < 0) {
            if (errno == EINTR) continue;
            self->error = errno;
            return PARK_POLL_ERROR;
        }
        if (p[1].revents) return PARK_PAUSED;
        if (r == 0 || !p[0].revents) continue;
        ssize_t n = read(self->port_fd, self->buf, READ_MAX);
        if (n < 0) {
            if (errno == EAGAIN || errno == EINTR) continue;
            self->error = errno;
            return PARK_READ_ERROR;
        }
        if (n == 0) return PARK_EOF;
        double t = monotonic_s();
        self->bytes_read += (unsigned long long)n;
        self->last_read = t;
        ping_watchdog(self, t);
        Py_ssize_t k = lane_take(lane, self->buf, n, t, &self->st, self->texts, self->ends);
        if (k <= 0) {
            self->buf_len = n;
            self->buf_t = t;
            return PARK_DECLINED;
        }
        self->frames += k;
        Py_ssize_t len = build_packets(self, k);
        if (len < 0) { /* too long for the table: Python frames and writes them */
            self->packets_len = self->packets_done = 0;
            self->k_unsent = k;
            self->buf_t = t;
            self->error = 0;
            return PARK_UNSENT;
        }
        ssize_t w = send(self->sock_fd, self->packets, (size_t)len, MSG_DONTWAIT | MSG_NOSIGNAL);
        if (w != len) {
            self->packets_len = len;
            self->packets_done = w < 0 ? 0 : w;
            self->k_unsent = k;
            self->buf_t = t;
            self->error = w < 0 ? errno : 0;
            return PARK_UNSENT;
        }
        self->sent += k;
        if (self->n_latencies < MAX_LATENCIES)
            self->latencies[self->n_latencies++] = monotonic_s() - t;
    }
}

static void *stream_main(void *arg) {
    Stream *self = arg;
    pthread_mutex_lock(&self->mu);
    for (;;) {
        while (!self->granted && !self->quit) pthread_cond_wait(&self->cv, &self->mu);
        if (self->quit) break;
        pthread_mutex_unlock(&self->mu);
        int reason = stream_granted(self);
        pthread_mutex_lock(&self->mu);
        self->reason = reason;
        self->granted = 0;
        self->parked = 1;
        pthread_cond_broadcast(&self->cv);
        uint64_t one = 1;
        (void)!write(self->wake_fd, &one, sizeof one);
    }
    pthread_mutex_unlock(&self->mu);
    return NULL;
}

static void Stream_dealloc(Stream *self) {
    if (self->started) {
        pthread_mutex_lock(&self->mu);
        self->quit = 1;
        pthread_cond_broadcast(&self->cv);
        pthread_mutex_unlock(&self->mu);
        uint64_t one = 1;
        (void)!write(self->ctl_fd, &one, sizeof one);
        Py_BEGIN_ALLOW_THREADS
        pthread_join(self->thread, NULL);
        Py_END_ALLOW_THREADS
        pthread_mutex_destroy(&self->mu);
        pthread_cond_destroy(&self->cv);
    }
    if (self->sock_fd >= 0) close(self->sock_fd);
    if (self->ctl_fd >= 0) close(self->ctl_fd);
    if (self->wake_fd >= 0) close(self->wake_fd);
    if (self->lane != NULL) self->lane->lent = 0;
    Py_XDECREF(self->lane);
    PyMem_RawFree(self->buf);
    PyMem_RawFree(self->texts);
    PyMem_RawFree(self->packets);
    PyMem_RawFree(self->fixed);
    Py_TYPE(self)->tp_free((PyObject *)self);
}

static PyObject *Stream_new(PyTypeObject *type, PyObject *args, PyObject *kw) {
    (void)args;
    (void)kw;
    Stream *self = (Stream *)type->tp_alloc(type, 0);
    if (self == NULL) return NULL;
    self->port_fd = self->ctl_fd = self->wake_fd = self->sock_fd = self->notify_fd = -1;
    return (PyObject *)self;
}

/* Stream(lane, fixed_headers): the reader thread of one lane, started here, idle until a
 * grant; fixed_headers: mqtt_frames.fixed_headers(). */
static int Stream_init(Stream *self, PyObject *args, PyObject *kw) {
    static char *names[] = {"lane", "fixed_headers", NULL};
    PyObject *lane;
    Py_buffer fixed;
    if (self->started) {
        PyErr_SetString(PyExc_RuntimeError, "Stream is already initialised");
        return -1;
    }
    if (!PyArg_ParseTupleAndKeywords(args, kw, "O!y*", names, &LaneType, &lane, &fixed))
        return -1;
    if (fixed.len != 3 * (FIXED_HEADERS_UP_TO + 1)) {
        PyBuffer_Release(&fixed);
        PyErr_SetString(PyExc_ValueError, "fixed_headers: not mqtt_frames.fixed_headers()");
        return -1;
    }
    self->fixed = PyMem_RawMalloc((size_t)fixed.len);
    if (self->fixed != NULL) memcpy(self->fixed, fixed.buf, (size_t)fixed.len);
    PyBuffer_Release(&fixed);
    Py_INCREF(lane);
    self->lane = (Lane *)lane;
    self->ctl_fd = eventfd(0, EFD_NONBLOCK | EFD_CLOEXEC);
    self->wake_fd = eventfd(0, EFD_NONBLOCK | EFD_CLOEXEC);
    self->buf = PyMem_RawMalloc(READ_MAX);
    self->texts = PyMem_RawMalloc((size_t)self->lane->out_cap);
    self->packets =
        PyMem_RawMalloc((size_t)self->lane->out_cap + MAX_FRAMES * (5 + sizeof self->topic_head));
    if (self->ctl_fd < 0 || self->wake_fd < 0) {
        PyErr_SetFromErrno(PyExc_OSError);
        return -1;
    }
    if (self->buf == NULL || self->texts == NULL || self->packets == NULL || self->fixed == NULL) {
        PyErr_NoMemory();
        return -1;
    }
    pthread_mutex_init(&self->mu, NULL);
    pthread_cond_init(&self->cv, NULL);
    /* Signals are the main thread's (Python's handlers, the event loop's wake-up): the reader
     * starts with all of them blocked. */
    sigset_t all, before;
    sigfillset(&all);
    pthread_sigmask(SIG_BLOCK, &all, &before);
    int failed = pthread_create(&self->thread, NULL, stream_main, self);
    pthread_sigmask(SIG_SETMASK, &before, NULL);
    if (failed) {
        PyErr_SetString(PyExc_OSError, "cannot start the reader thread");
        return -1;
    }
    self->started = 1;
    return 0;
}

/* grant(g: stream.Grant): lend the port and the socket; g's fields: port_fd, sock_fd,
 * topic_head, state (LaneState), notify_fd, watchdog_s, next_ping, heartbeat_s. */
static PyObject *Stream_grant(Stream *self, PyObject *g) {
    int port_fd, sock_fd, notify_fd;
    Py_buffer head;
    LaneState st = {0};
    double watchdog_s, next_ping, heartbeat_s;
    if (!PyArg_ParseTuple(g, "iiy*O&iddd;a Grant", &port_fd, &sock_fd, &head, parse_state, &st,
                          &notify_fd, &watchdog_s, &next_ping, &heartbeat_s))
        return NULL;
    if (head.len > (Py_ssize_t)sizeof self->topic_head) {
        PyBuffer_Release(&head);
        PyErr_SetString(PyExc_ValueError, "topic too long");
        return NULL;
    }
    pthread_mutex_lock(&self->mu);
    int busy = self->granted || self->lane->lent;
    pthread_mutex_unlock(&self->mu);
    if (busy) {
        PyBuffer_Release(&head);
        PyErr_SetString(PyExc_RuntimeError, "the reader thread holds a grant already");
        return NULL;
    }
    int dup_fd = fcntl(sock_fd, F_DUPFD_CLOEXEC, 3);
    if (dup_fd < 0) {
        PyBuffer_Release(&head);
        return PyErr_SetFromErrno(PyExc_OSError);
    }
    memcpy(self->topic_head, head.buf, (size_t)head.len);
    self->topic_head_len = head.len;
    PyBuffer_Release(&head);
    self->sock_fd = dup_fd;
    self->port_fd = port_fd;
    self->notify_fd = notify_fd;
    self->watchdog_s = watchdog_s;
    self->next_ping = next_ping;
    self->heartbeat_s = heartbeat_s;
    self->st = st;
    self->frames = self->sent = 0;
    self->bytes_read = 0;
    self->last_read = 0;
    self->n_latencies = 0;
    self->reason = PARK_NONE;
    self->error = 0;
    self->buf_len = self->k_unsent = 0;
    self->granted_at = monotonic_s();
    self->lane->lent = 1;
    pthread_mutex_lock(&self->mu);
    self->parked = 0;
    self->granted = 1;
    pthread_cond_broadcast(&self->cv);
    pthread_mutex_unlock(&self->mu);
    Py_RETURN_NONE;
}

/* pause(): park the thread now (it finishes the read in hand); returns when it has. */
static PyObject *Stream_pause(Stream *self, PyObject *unused) {
    (void)unused;
    if (!self->lane->lent) Py_RETURN_NONE;
    uint64_t one = 1;
    (void)!write(self->ctl_fd, &one, sizeof one);
    Py_BEGIN_ALLOW_THREADS
    pthread_mutex_lock(&self->mu);
    while (!self->parked) pthread_cond_wait(&self->cv, &self->mu);
    pthread_mutex_unlock(&self->mu);
    Py_END_ALLOW_THREADS
    Py_RETURN_NONE;
}

/* settle() -> None (not parked) | Settled: the grant's results, once parked; the port and the
 * socket are the loop's again. */
static PyObject *Stream_settle(Stream *self, PyObject *unused) {
    (void)unused;
    pthread_mutex_lock(&self->mu);
    int parked = self->parked;
    pthread_mutex_unlock(&self->mu);
    if (!self->lane->lent || !parked) Py_RETURN_NONE;
    uint64_t drained;
    (void)!read(self->ctl_fd, &drained, sizeof drained);
    close(self->sock_fd);
    self->sock_fd = -1;
    self->lane->lent = 0;
    PyObject *lat = PyList_New(self->n_latencies);
    if (lat == NULL) return NULL;
    for (Py_ssize_t i = 0; i < self->n_latencies; i++) {
        PyObject *x = PyFloat_FromDouble(self->latencies[i]);
        if (x == NULL) {
            Py_DECREF(lat);
            return NULL;
        }
        PyList_SET_ITEM(lat, i, x);
    }
    PyObject *declined = Py_None, *unsent = Py_None;
    Py_INCREF(Py_None);
    Py_INCREF(Py_None);
    if (self->reason == PARK_DECLINED) {
        Py_DECREF(declined);
        PyObject *d[2] = {PyBytes_FromStringAndSize((const char *)self->buf, self->buf_len),
                          PyFloat_FromDouble(self->buf_t)};
        declined = named(&DeclinedType, 2, d);
    } else if (self->reason == PARK_UNSENT) {
        Py_DECREF(unsent);
        PyObject *u[4] = {PyBytes_FromStringAndSize(self->packets, self->packets_len),
                          PyLong_FromSsize_t(self->packets_done),
                          payload_list(self->texts, self->ends, self->k_unsent),
                          PyFloat_FromDouble(self->buf_t)};
        unsent = named(&UnsentType, 4, u);
    }
    const LaneState *st = &self->st;
    PyObject *after[5] = {PyLong_FromLongLong(st->next_seq), PyLong_FromLongLong(st->last_fc),
                          PyLong_FromLongLong(st->last_ts), PyLong_FromLongLong(st->epoch),
                          PyFloat_FromDouble(st->last_time)};
    PyObject *items[11] = {
        PyLong_FromLong(self->reason),           PyLong_FromLong(self->error),
        PyLong_FromLongLong(self->frames),       PyLong_FromLongLong(self->sent),
        PyLong_FromUnsignedLongLong(self->bytes_read), PyFloat_FromDouble(self->last_read),
        lat,                                     PyFloat_FromDouble(self->next_ping),
        named(&LaneAfterType, 5, after),         declined,
        unsent};
    return named(&SettledType, 11, items);
}

static PyObject *Stream_wake_fd(Stream *self, void *closure) {
    (void)closure;
    return PyLong_FromLong(self->wake_fd);
}

static PyMethodDef Stream_methods[] = {
    {"grant", (PyCFunction)Stream_grant, METH_O,
     "grant(g: Grant): lend the port and the socket to the reader thread."},
    {"pause", (PyCFunction)Stream_pause, METH_NOARGS,
     "Park the reader thread; returns once it has."},
    {"settle", (PyCFunction)Stream_settle, METH_NOARGS,
     "The results of the grant once the thread parked (None before), and the port back."},
    {NULL, NULL, 0, NULL},
};

static PyGetSetDef Stream_getset[] = {
    {"wake_fd", (getter)Stream_wake_fd, NULL, "eventfd the thread writes when it parks", NULL},
    {NULL, NULL, NULL, NULL, NULL},
};

static PyTypeObject StreamType = {
    PyVarObject_HEAD_INIT(NULL, 0)
    .tp_name = "mocapd.fastpath._lane.Stream",
    .tp_basicsize = sizeof(Stream),
    .tp_flags = Py_TPFLAGS_DEFAULT,
    .tp_doc = "The reader thread of one lane (see mocapd/fastpath/stream.py).",
    .tp_new = Stream_new,
    .tp_init = (initproc)Stream_init,
    .tp_dealloc = (destructor)Stream_dealloc,
    .tp_methods = Stream_methods,
    .tp_getset = Stream_getset,
};

static struct PyModuleDef lane_module = {
    PyModuleDef_HEAD_INIT, "mocapd.fastpath._lane",
    "The daemon's steady state in C (see mocapd/fastpath/lane.py).", -1, NULL, NULL, NULL, NULL, NULL,
};

PyMODINIT_FUNC PyInit__lane(void) {
    if (PyType_Ready(&LaneType) < 0 || PyType_Ready(&StreamType) < 0) return NULL;
    if (PyStructSequence_InitType2(&TakenType, &taken_desc) < 0 ||
        PyStructSequence_InitType2(&LaneAfterType, &lane_after_desc) < 0 ||
        PyStructSequence_InitType2(&DeclinedType, &declined_desc) < 0 ||
        PyStructSequence_InitType2(&UnsentType, &unsent_desc) < 0 ||
        PyStructSequence_InitType2(&SettledType, &settled_desc) < 0)
        return NULL;
    PyObject *m = PyModule_Create(&lane_module);
    if (m == NULL) return NULL;
    PyTypeObject *seqs[] = {&TakenType, &LaneAfterType, &DeclinedType, &UnsentType, &SettledType};
    const char *seq_names[] = {"Taken", "LaneAfter", "Declined", "Unsent", "Settled"};
    for (int i = 0; i < 5; i++) {
        Py_INCREF(seqs[i]);
        if (PyModule_AddObject(m, seq_names[i], (PyObject *)seqs[i]) < 0) {
            Py_DECREF(seqs[i]);
            Py_DECREF(m);
            return NULL;
        }
    }
    Py_INCREF(&LaneType);
    if (PyModule_AddObject(m, "Lane", (PyObject *)&LaneType) < 0) {
        Py_DECREF(&LaneType);
        Py_DECREF(m);
        return NULL;
    }
    Py_INCREF(&StreamType);
    if (PyModule_AddObject(m, "Stream", (PyObject *)&StreamType) < 0) {
        Py_DECREF(&StreamType);
        Py_DECREF(m);
        return NULL;
    }
    return m;
}
