/* multical._kernel: the geometric identification's inner loop, compiled (optional).
 *
 * The same algorithm as the pure-numpy path of multical/identify/solver.py (solve(): the
 * linearised step, then Levenberg-Marquardt with a frozen Jacobian while the gain ratio is
 * within 25 % of 1) and the same kinematics as multical/kinematics/twists.py (FK of an MDH
 * table and the TCP's derivative by each selected MDH parameter), for the common case only:
 * the geometric model, unweighted, every unknown identified (no reduced basis). At the 40
 * readings of a session every step of the numpy path is per-call overhead (several hundred
 * numpy calls per solve); here the whole loop is a few tens of microseconds of arithmetic.
 *
 * Built by setuptools at install (setup.py, an optional extension: where it does not build,
 * the package runs the numpy path). tests/identify/test_kernel.py checks both paths agree.
 * Buffers come from the Python wrapper (C-contiguous float64 / int64 numpy arrays); sizes
 * are checked here against the dimensions passed.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

/* ---- kinematics ---------------------------------------------------------------------- */

typedef struct {
    int n, N, k;             /* configurations, links, selected parameters */
    const double *mdh0;      /* (N, 5) nominal TCP model */
    const int64_t *sel;      /* (k,) flat parameter indices 5 * link + column */
    const double *cq, *sq;   /* (n, N) cos, sin of the joint angles */
    double *mdh;             /* (N, 5) scratch: the model being evaluated */
    double *axes;            /* (N, 5, 3) scratch per configuration: link axes, points */
} Kin;

/* TCP (3,) of configuration j of table m; if dcol is given, d TCP / d (all 5N parameters)
 * into dcol (5N, 3). ct, st: cos, sin of theta per link; ca, sa, cb, sb: alpha, beta. */
static void
fk_one(const Kin *K, int j, const double *m, const double *ct, const double *st,
       const double *ca, const double *sa, const double *cb, const double *sb, double *p,
       double *dcol)
{
    const int N = K->N;
    /* frame: columns x, y, z and origin o, base coordinates */
    double x[3] = {1, 0, 0}, y[3] = {0, 1, 0}, z[3] = {0, 0, 1}, o[3] = {0, 0, 0};
    double *ax = K->axes;
    for (int i = 0; i < N; i++) {
        const double *row = m + 5 * i;
        const double cqi = K->cq[j * N + i], sqi = K->sq[j * N + i];
        /* Rz(q + theta): c = cos(q) cos(theta) - sin(q) sin(theta), ... */
        const double c = cqi * ct[i] - sqi * st[i], s = sqi * ct[i] + cqi * st[i];
        double xf[3], yf[3];
        for (int r = 0; r < 3; r++) {
            xf[r] = c * x[r] + s * y[r];
            yf[r] = -s * x[r] + c * y[r];
        }
        double *a = ax + 15 * i; /* z, o (joint), x_F, c (point), y_G */
        const double d = row[1], al = row[2];
        double cpt[3];
        for (int r = 0; r < 3; r++) {
            a[r] = z[r];
            a[3 + r] = o[r];
            a[6 + r] = xf[r];
            cpt[r] = o[r] + d * z[r] + al * xf[r];
        }
        /* Rx(alpha): y_G = c y_F + s z, z_G = -s y_F + c z */
        double yg[3], zg[3];
        for (int r = 0; r < 3; r++) {
            yg[r] = ca[i] * yf[r] + sa[i] * z[r];
            zg[r] = -sa[i] * yf[r] + ca[i] * z[r];
        }
        /* Ry(beta): x_H = c x_F - s z_G, z_H = s x_F + c z_G */
        for (int r = 0; r < 3; r++) {
            a[9 + r] = cpt[r];
            a[12 + r] = yg[r];
            x[r] = cb[i] * xf[r] - sb[i] * zg[r];
            z[r] = sb[i] * xf[r] + cb[i] * zg[r];
            y[r] = yg[r];
            o[r] = cpt[r];
        }
    }
    p[0] = o[0], p[1] = o[1], p[2] = o[2];
    if (dcol == NULL)
        return;
    for (int i = 0; i < N; i++) {
        const double *a = ax + 15 * i;
        const double *zj = a, *oj = a + 3, *xf = a + 6, *cp = a + 9, *yg = a + 12;
        double u[3] = {p[0] - oj[0], p[1] - oj[1], p[2] - oj[2]};
        double v[3] = {p[0] - cp[0], p[1] - cp[1], p[2] - cp[2]};
        double *dc = dcol + 15 * i;
        /* theta: z x (p - o); d: z; a: x_F; alpha: x_F x (p - c); beta: y_G x (p - c) */
        dc[0] = zj[1] * u[2] - zj[2] * u[1];
        dc[1] = zj[2] * u[0] - zj[0] * u[2];
        dc[2] = zj[0] * u[1] - zj[1] * u[0];
        dc[3] = zj[0], dc[4] = zj[1], dc[5] = zj[2];
        dc[6] = xf[0], dc[7] = xf[1], dc[8] = xf[2];
        dc[9] = xf[1] * v[2] - xf[2] * v[1];
        dc[10] = xf[2] * v[0] - xf[0] * v[2];
        dc[11] = xf[0] * v[1] - xf[1] * v[0];
        dc[12] = yg[1] * v[2] - yg[2] * v[1];
        dc[13] = yg[2] * v[0] - yg[0] * v[2];
        dc[14] = yg[0] * v[1] - yg[1] * v[0];
    }
}

/* TCP (n, 3) of table m; with J (3n, ld), the selected parameters' columns 0..k-1 of it. */
static void
evaluate(const Kin *K, const double *m, double *tcp, double *J, int ld, double *dcol)
{
    const int N = K->N, n = K->n, k = K->k;
    double trig[6 * 64];
    double *ct = trig, *st = trig + N, *ca = trig + 2 * N, *sa = trig + 3 * N,
           *cb = trig + 4 * N, *sb = trig + 5 * N;
    for (int i = 0; i < N; i++) {
        ct[i] = cos(m[5 * i]), st[i] = sin(m[5 * i]);
        ca[i] = cos(m[5 * i + 3]), sa[i] = sin(m[5 * i + 3]);
        cb[i] = cos(m[5 * i + 4]), sb[i] = sin(m[5 * i + 4]);
    }
    for (int j = 0; j < n; j++) {
        fk_one(K, j, m, ct, st, ca, sa, cb, sb, tcp + 3 * j, J ? dcol : NULL);
        if (J == NULL)
            continue;
        for (int c = 0; c < 3; c++) {
            double *Jr = J + (size_t)(3 * j + c) * ld;
            for (int s = 0; s < k; s++)
                Jr[s] = dcol[3 * K->sel[s] + c];
        }
    }
}

/* the model with errors e added to the selected parameters */
static const double *
model(const Kin *K, const double *e)
{
    const int size = 5 * K->N;
    memcpy(K->mdh, K->mdh0, sizeof(double) * size);
    for (int s = 0; s < K->k; s++)
        K->mdh[K->sel[s]] += e[s];
    return K->mdh;
}

/* ---- small dense algebra --------------------------------------------------------------- */

/* w = p_W R^T (n, 3); r = tcp - (w + t) (3n,) */
static void
residual(int n, const double *pW, const double *R, const double *t, const double *tcp,
         double *w, double *r)
{
    for (int j = 0; j < n; j++) {
        const double *pj = pW + 3 * j;
        for (int c = 0; c < 3; c++) {
            double v = R[3 * c] * pj[0] + R[3 * c + 1] * pj[1] + R[3 * c + 2] * pj[2];
            if (w)
                w[3 * j + c] = v;
            r[3 * j + c] = tcp[3 * j + c] - (v + t[c]);
        }
    }
}

/* pose columns (omega, v) of J (3n, p): [w]_x and -I */
static void
pose_columns(int n, int p, const double *w, double *J)
{
    for (int j = 0; j < n; j++) {
        const double w0 = w[3 * j], w1 = w[3 * j + 1], w2 = w[3 * j + 2];
        double *r0 = J + (size_t)(3 * j) * p + p - 6, *r1 = r0 + p, *r2 = r1 + p;
        r0[0] = 0.0, r0[1] = -w2, r0[2] = w1, r0[3] = -1.0, r0[4] = 0.0, r0[5] = 0.0;
        r1[0] = w2, r1[1] = 0.0, r1[2] = -w0, r1[3] = 0.0, r1[4] = -1.0, r1[5] = 0.0;
        r2[0] = -w1, r2[1] = w0, r2[2] = 0.0, r2[3] = 0.0, r2[4] = 0.0, r2[5] = -1.0;
    }
}

/* A = J^T J (p, p), J (m, p), m a multiple of 3: the upper triangle three rows (one
 * configuration) at a time, then mirrored */
static void
normal_matrix(int m, int p, const double *J, double *A)
{
    memset(A, 0, sizeof(double) * p * p);
    for (int r = 0; r + 2 < m; r += 3) {
        const double *J0 = J + (size_t)r * p, *J1 = J0 + p, *J2 = J1 + p;
        for (int a = 0; a < p; a++) {
            const double v0 = J0[a], v1 = J1[a], v2 = J2[a];
            double *Aa = A + (size_t)a * p;
            for (int b = a; b < p; b++)
                Aa[b] += v0 * J0[b] + v1 * J1[b] + v2 * J2[b];
        }
    }
    for (int a = 0; a < p; a++)
        for (int b = a + 1; b < p; b++)
            A[b * p + a] = A[a * p + b];
}

/* g = J^T r */
static void
gradient(int m, int p, const double *J, const double *r, double *g)
{
    memset(g, 0, sizeof(double) * p);
    for (int i = 0; i < m; i++) {
        const double *Ji = J + (size_t)i * p;
        const double ri = r[i];
        for (int a = 0; a < p; a++)
            g[a] += Ji[a] * ri;
    }
}

/* Solve M x = b for symmetric positive definite M (p, p) by its Cholesky factor, computed
 * in L (scratch (p, p)) right-looking (each column's update of the trailing rows is a run of
 * independent multiply-adds, not a dot product); returns 0, or -1 where M is not positive
 * definite (a pivot not above 0, as LAPACK's dpotrf decides). */
static int
spd_solve(int p, const double *M, const double *b, double *L, double *x)
{
    memcpy(L, M, sizeof(double) * p * p); /* the lower triangle is used */
    for (int j = 0; j < p; j++) {
        double *Lj = L + (size_t)j * p;
        const double d = Lj[j];
        if (!(d > 0.0))
            return -1;
        const double s = sqrt(d), inv = 1.0 / s;
        Lj[j] = s;
        for (int i = j + 1; i < p; i++)
            L[(size_t)i * p + j] *= inv;
        for (int i = j + 1; i < p; i++) {
            double *Li = L + (size_t)i * p;
            const double f = Li[j];
            for (int c = j + 1; c <= i; c++)
                Li[c] -= f * L[(size_t)c * p + j];
        }
    }
    for (int i = 0; i < p; i++) { /* L y = b */
        double v = b[i];
        for (int c = 0; c < i; c++)
            v -= L[i * p + c] * x[c];
        x[i] = v / L[i * p + i];
    }
    for (int i = p - 1; i >= 0; i--) { /* L^T x = y */
        double v = x[i];
        for (int c = i + 1; c < p; c++)
            v -= L[c * p + i] * x[c];
        x[i] = v / L[i * p + i];
    }
    return 0;
}

/* Rodrigues for one small rotation vector, times R: out = Exp(omega) R (solver._rotation) */
static void
rotate(const double *omega, const double *R, double *out)
{
    const double x = omega[0], y = omega[1], z = omega[2];
    const double theta2 = x * x + y * y + z * z;
    double a, b;
    if (theta2 < 1e-16) {
        a = 1.0 - theta2 / 6.0, b = 0.5 - theta2 / 24.0;
    } else {
        const double theta = sqrt(theta2);
        a = sin(theta) / theta, b = (1.0 - cos(theta)) / theta2;
    }
    const double E[9] = {
        1.0 - b * (y * y + z * z), b * x * y - a * z, b * x * z + a * y,
        b * x * y + a * z, 1.0 - b * (x * x + z * z), b * y * z - a * x,
        b * x * z - a * y, b * y * z + a * x, 1.0 - b * (x * x + y * y),
    };
    for (int i = 0; i < 3; i++)
        for (int c = 0; c < 3; c++)
            out[3 * i + c] = E[3 * i] * R[c] + E[3 * i + 1] * R[3 + c] + E[3 * i + 2] * R[6 + c];
}

/* (e, R, t) + delta -> (e2, R2, t2) */
static void
retract(int k, const double *e, const double *R, const double *t, const double *delta,
        double *e2, double *R2, double *t2)
{
    for (int s = 0; s < k; s++)
        e2[s] = e[s] + delta[s];
    rotate(delta + k, R, R2);
    for (int c = 0; c < 3; c++)
        t2[c] = t[c] + delta[k + 3 + c];
}

static double
dot(int n, const double *a, const double *b)
{
    double s = 0.0;
    for (int i = 0; i < n; i++)
        s += a[i] * b[i];
    return s;
}

/* ---- the solve ------------------------------------------------------------------------- */

#define GAUSS_NEWTON_LAMBDA 1e-4
#define GTOL 1e-6
#define JACOBIAN_REUSE_MM 0.01

enum { MSG_LIMIT = 0, MSG_STEP = 1, MSG_NO_DECREASE = 2 };

typedef struct {
    Py_buffer b;
    int held;
} Buf;

static int
take(PyObject *obj, Buf *buf, Py_ssize_t n_items, Py_ssize_t item, int writable,
     const char *name)
{
    if (PyObject_GetBuffer(obj, &buf->b, writable ? PyBUF_WRITABLE | PyBUF_C_CONTIGUOUS
                                                  : PyBUF_C_CONTIGUOUS) < 0)
        return -1;
    buf->held = 1;
    if (buf->b.len != n_items * item) {
        PyErr_Format(PyExc_ValueError, "%s: %zd bytes, expected %zd", name, buf->b.len,
                     n_items * item);
        return -1;
    }
    return 0;
}

static void
drop(Buf *bufs, int count)
{
    for (int i = 0; i < count; i++)
        if (bufs[i].held)
            PyBuffer_Release(&bufs[i].b);
}

/* tcp_jacobian(n, N, k, ld, mdh, cq, sq, sel, tcp_out, J_out): TCP (n, 3) of the table mdh
 * (N, 5) at the joints whose cosines and sines are cq, sq (n, N); if J_out (3n, ld) is not
 * None, d TCP / d (selected parameters) into its first k columns (the rest untouched). */
static PyObject *
py_tcp_jacobian(PyObject *self, PyObject *args)
{
    PyObject *o_mdh, *o_cq, *o_sq, *o_sel, *o_tcp, *o_J;
    int n, N, k, ld;
    if (!PyArg_ParseTuple(args, "iiiiOOOOOO", &n, &N, &k, &ld, &o_mdh, &o_cq, &o_sq, &o_sel,
                          &o_tcp, &o_J))
        return NULL;
    if (n < 0 || N < 1 || N > 64 || k < 0 || ld < k) {
        PyErr_SetString(PyExc_ValueError, "bad dimensions");
        return NULL;
    }
    Buf b[6] = {{{0}}};
    PyObject *ret = NULL;
    double *scratch = NULL;
    int has_J = o_J != Py_None;
    if (take(o_mdh, &b[0], 5 * N, 8, 0, "mdh") || take(o_cq, &b[1], (Py_ssize_t)n * N, 8, 0, "cq") ||
        take(o_sq, &b[5], (Py_ssize_t)n * N, 8, 0, "sq") || take(o_sel, &b[2], k, 8, 0, "sel") ||
        take(o_tcp, &b[3], 3 * (Py_ssize_t)n, 8, 1, "tcp") ||
        (has_J && take(o_J, &b[4], 3 * (Py_ssize_t)n * ld, 8, 1, "J")))
        goto done;
    const int64_t *sel = b[2].b.buf;
    for (int s = 0; s < k; s++)
        if (sel[s] < 0 || sel[s] >= 5 * N) {
            PyErr_SetString(PyExc_ValueError, "sel out of range");
            goto done;
        }
    scratch = malloc(sizeof(double) * (15 * (size_t)N * 2));
    if (!scratch) {
        PyErr_NoMemory();
        goto done;
    }
    Kin K = {n, N, k, b[0].b.buf, sel, b[1].b.buf, b[5].b.buf, NULL, scratch};
    double *dcol = scratch + 15 * N;
    Py_BEGIN_ALLOW_THREADS
    evaluate(&K, K.mdh0, b[3].b.buf, has_J ? b[4].b.buf : NULL, ld, dcol);
    Py_END_ALLOW_THREADS
    ret = Py_None;
    Py_INCREF(ret);
done:
    free(scratch);
    drop(b, 6);
    return ret;
}

/* solve(n, N, k, max_iterations, linear_step, step_tol_mm, ftol, mdh0, cq, sq, p_W, sel,
 *       step_scale, e, R, t, tcp, J, A, raw) -> (status, iterations, n_fk, n_jac, message)
 *
 * In: mdh0 (N, 5), cq, sq (n, N) the joint angles' cosines and sines, p_W (n, 3), sel (k,) int64, step_scale (k + 6,), R (3, 3) and
 * t (3,) the start, tcp (n, 3) the nominal TCP, J (3n, k + 6) with the nominal error
 * columns. Out: e (k,), R, t, tcp at the solution, J the last Jacobian (pose columns
 * included), A its normal matrix, raw (n, 3) the residual. status 0, or -1 where the
 * linearised step's normal matrix is not positive definite (the caller then takes the numpy
 * path, whose least-squares fallback handles it). message: 0 iteration limit, 1 step below
 * tolerance, 2 no further decrease possible. */
static PyObject *
py_solve(PyObject *self, PyObject *args)
{
    int n, N, k, max_it, linear_step;
    double step_tol, ftol;
    PyObject *o[13];
    if (!PyArg_ParseTuple(args, "iiiipddOOOOOOOOOOOOO", &n, &N, &k, &max_it, &linear_step,
                          &step_tol, &ftol, &o[0], &o[1], &o[12], &o[2], &o[3], &o[4], &o[5],
                          &o[6], &o[7], &o[8], &o[9], &o[10], &o[11]))
        return NULL;
    if (n < 1 || N < 1 || N > 64 || k < 0) {
        PyErr_SetString(PyExc_ValueError, "bad dimensions");
        return NULL;
    }
    const int p = k + 6, m = 3 * n;
    const Py_ssize_t nn = n;
    Buf b[13] = {{{0}}};
    PyObject *ret = NULL;
    double *work = NULL;
    if (take(o[0], &b[0], 5 * N, 8, 0, "mdh0") || take(o[1], &b[1], nn * N, 8, 0, "cq") ||
        take(o[12], &b[12], nn * N, 8, 0, "sq") ||
        take(o[2], &b[2], 3 * nn, 8, 0, "p_W") || take(o[3], &b[3], k, 8, 0, "sel") ||
        take(o[4], &b[4], p, 8, 0, "step_scale") || take(o[5], &b[5], k, 8, 1, "e") ||
        take(o[6], &b[6], 9, 8, 1, "R") || take(o[7], &b[7], 3, 8, 1, "t") ||
        take(o[8], &b[8], 3 * nn, 8, 1, "tcp") || take(o[9], &b[9], (Py_ssize_t)m * p, 8, 1, "J") ||
        take(o[10], &b[10], (Py_ssize_t)p * p, 8, 1, "A") || take(o[11], &b[11], 3 * nn, 8, 1, "raw"))
        goto done;
    const int64_t *sel = b[3].b.buf;
    for (int s = 0; s < k; s++)
        if (sel[s] < 0 || sel[s] >= 5 * N) {
            PyErr_SetString(PyExc_ValueError, "sel out of range");
            goto done;
        }
    /* scratch: model, axes, dcol, and the loop's vectors and matrices */
    size_t sizes[] = {5 * N, 15 * N, 15 * N, 3 * nn /* w */, m /* r */,
                      m /* r_t */, 3 * nn /* tcp_t */, p /* sd */, p /* scale */, p /* g */,
                      (size_t)p * p /* damped */, (size_t)p * p /* L */, p /* z */,
                      p /* delta */, p /* Az */, k + 1 /* e_t */, (size_t)k + 1 /* e_r */};
    size_t total = 0;
    for (size_t i = 0; i < sizeof(sizes) / sizeof(sizes[0]); i++)
        total += sizes[i];
    work = malloc(sizeof(double) * total);
    if (!work) {
        PyErr_NoMemory();
        goto done;
    }
    double *ptr[sizeof(sizes) / sizeof(sizes[0])];
    {
        double *cur = work;
        for (size_t i = 0; i < sizeof(sizes) / sizeof(sizes[0]); i++)
            ptr[i] = cur, cur += sizes[i];
    }
    double *mdh = ptr[0], *axes = ptr[1], *dcol = ptr[2], *w = ptr[3], *r = ptr[4],
           *r_t = ptr[5], *tcp_t = ptr[6], *sd = ptr[7], *scale = ptr[8], *g = ptr[9],
           *damped = ptr[10], *L = ptr[11], *z = ptr[12], *delta = ptr[13], *Az = ptr[14],
           *e_t = ptr[15];
    const double *pW = b[2].b.buf, *step_scale = b[4].b.buf;
    double *e = b[5].b.buf, *R = b[6].b.buf, *t = b[7].b.buf, *tcp = b[8].b.buf,
           *J = b[9].b.buf, *A = b[10].b.buf, *raw = b[11].b.buf;
    int status = 0, it = 0, n_fk = 1, n_jac = 1, message = MSG_LIMIT;
    Py_BEGIN_ALLOW_THREADS
    Kin K = {n, N, k, b[0].b.buf, sel, b[1].b.buf, b[12].b.buf, mdh, axes};
    double R_t[9], t_t[3];
    memset(e, 0, sizeof(double) * k);
    residual(n, pW, R, t, tcp, w, r);
    pose_columns(n, p, w, J);
    if (linear_step) {
        normal_matrix(m, p, J, A);
        gradient(m, p, J, r, g);
        if (spd_solve(p, A, g, L, z) != 0) {
            status = -1;
            goto unlocked;
        }
        for (int a = 0; a < p; a++)
            delta[a] = -z[a];
        retract(k, e, R, t, delta, e_t, R_t, t_t);
        memcpy(e, e_t, sizeof(double) * k), memcpy(R, R_t, sizeof R_t), memcpy(t, t_t, sizeof t_t);
        evaluate(&K, model(&K, e), tcp, J, p, dcol);
        n_fk++, n_jac++;
        residual(n, pW, R, t, tcp, w, r);
        pose_columns(n, p, w, J);
    }
    normal_matrix(m, p, J, A);
    int have_A = 1;
    for (int a = 0; a < p; a++) {
        sd[a] = sqrt(A[a * p + a]);
        scale[a] = sd[a] == 0.0 ? 1.0 : sd[a];
    }
    double cost = 0.5 * dot(m, r, r), lam = 1e-6, moved = 0.0;
    for (it = 1; it <= max_it; it++) {
        if (!have_A) {
            normal_matrix(m, p, J, A);
            have_A = 1;
            for (int a = 0; a < p; a++) {
                sd[a] = sqrt(A[a * p + a]);
                if (sd[a] > scale[a])
                    scale[a] = sd[a];
            }
        }
        gradient(m, p, J, r, g);
        memcpy(damped, A, sizeof(double) * p * p);
        for (int a = 0; a < p; a++)
            damped[a * p + a] += lam * (scale[a] * scale[a]);
        if (spd_solve(p, damped, g, L, z) != 0) {
            lam = fmax(lam * 10, 1e-6);
            continue;
        }
        double step_mm = 0.0;
        for (int a = 0; a < p; a++) {
            z[a] = -z[a];
            delta[a] = z[a];
            step_mm = fmax(step_mm, fabs(delta[a]) * step_scale[a]);
        }
        for (int a = 0; a < p; a++)
            Az[a] = dot(p, A + (size_t)a * p, z);
        const double predicted = -dot(p, g, z) - 0.5 * dot(p, z, Az);
        int stationary = lam <= GAUSS_NEWTON_LAMBDA;
        if (!stationary) { /* MINPACK's cosine test */
            const double rnorm = sqrt(2.0 * cost);
            double c = 0.0;
            for (int a = 0; a < p; a++)
                c = fmax(c, fabs(g[a]) / fmax(sd[a] * rnorm, 1e-300));
            stationary = c <= GTOL;
        }
        const int negligible = stationary && (step_mm <= step_tol || predicted <= ftol * cost);
        if (negligible && moved <= JACOBIAN_REUSE_MM) {
            retract(k, e, R, t, delta, e_t, R_t, t_t);
            memcpy(e, e_t, sizeof(double) * k), memcpy(R, R_t, sizeof R_t),
                memcpy(t, t_t, sizeof t_t);
            message = MSG_STEP;
            break;
        }
        retract(k, e, R, t, delta, e_t, R_t, t_t);
        evaluate(&K, model(&K, e_t), tcp_t, NULL, p, NULL);
        n_fk++;
        residual(n, pW, R_t, t_t, tcp_t, NULL, r_t);
        const double cost_t = 0.5 * dot(m, r_t, r_t);
        const double actual = cost - cost_t;
        const double rho = predicted > 0 ? actual / predicted : (actual >= 0 ? 1.0 : -1.0);
        const int stale = moved > JACOBIAN_REUSE_MM;
        if (actual < 0) {
            lam = fmax(lam * 4, 1e-9);
            if (negligible) {
                if (!stale) {
                    message = MSG_NO_DECREASE;
                    break;
                }
                lam = 1e-6;
                evaluate(&K, model(&K, e), tcp_t, J, p, dcol); /* refresh at (e, R) */
                n_jac++;
                residual(n, pW, R, t, tcp_t, w, r_t); /* w = p_W R^T */
                pose_columns(n, p, w, J);
                moved = 0.0;
                have_A = 0;
            }
            continue;
        }
        memcpy(e, e_t, sizeof(double) * k), memcpy(R, R_t, sizeof R_t), memcpy(t, t_t, sizeof t_t);
        memcpy(r, r_t, sizeof(double) * m), memcpy(tcp, tcp_t, sizeof(double) * 3 * n);
        cost = cost_t;
        const double f = 1 - (2 * rho - 1) * (2 * rho - 1) * (2 * rho - 1);
        lam = fmax(lam * fmax(1.0 / 3.0, f), 1e-12);
        moved += step_mm;
        if (fabs(rho - 1.0) > 0.25 || (negligible && moved > JACOBIAN_REUSE_MM)) {
            evaluate(&K, model(&K, e), tcp_t, J, p, dcol);
            n_jac++;
            residual(n, pW, R, t, tcp_t, w, r_t);
            pose_columns(n, p, w, J);
            moved = 0.0;
            have_A = 0;
        }
    }
    if (it > max_it)
        it = max_it;
    if (!have_A)
        normal_matrix(m, p, J, A);
    residual(n, pW, R, t, tcp, NULL, raw);
unlocked:
    Py_END_ALLOW_THREADS
    ret = Py_BuildValue("iiiii", status, it, n_fk, n_jac, message);
done:
    free(work);
    drop(b, 13);
    return ret;
}

static PyMethodDef methods[] = {
    {"tcp_jacobian", py_tcp_jacobian, METH_VARARGS,
     "tcp_jacobian(n, N, k, ld, mdh, cq, sq, sel, tcp_out, J_out): TCP, selected MDH columns"},
    {"solve", py_solve, METH_VARARGS, "the geometric identification's loop (see solver.py)"},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT, "multical._kernel",
    "The geometric identification's inner loop, compiled (see multical/_kernel.c).", -1,
    methods,
};

PyMODINIT_FUNC
PyInit__kernel(void)
{
    return PyModule_Create(&module);
}
