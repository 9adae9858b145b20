/*
 * c_extension_results.h: the Python objects of one Newton call built from a Caller's nec_result, as
 * c_marshal.read_result builds them: the NewtonResult (its Motion, gradient, Hessian, history and eigen pair)
 * and the Projection of the corrected estimator's terms entry; object.__new__ and the instance attributes set
 * in the dataclass's field order, as object.__setattr__ does for a frozen dataclass.
 *
 * Included by c_extension.c alone (after its Caller type and the classes configure() was given), so that the
 * extension stays one translation unit; its functions are static.
 *
 * References: codegen/templates/nec_solver.h (nec_result), paper Section 5.
 */
#ifndef NEC_C_EXTENSION_RESULTS_H
#define NEC_C_EXTENSION_RESULTS_H

static int finite_all(const double *a, Py_ssize_t k)
{
    for (Py_ssize_t i = 0; i < k; i++)
        if (!isfinite(a[i])) return 0;
    return 1;
}

static PyObject *new_array(int nd, npy_intp *shape, const double *from)
{
    PyObject *a = PyArray_SimpleNew(nd, shape, NPY_DOUBLE);
    if (a) {
        npy_intp k = PyArray_SIZE((PyArrayObject *)a);
        if (k) memcpy(PyArray_DATA((PyArrayObject *)a), from, sizeof(double) * (size_t)k);
    }
    return a;
}

/* object.__new__(cls) with the attributes names[i] = values[i] (object.__setattr__: a frozen dataclass);
 * steals the references of values (NULL entries: an error already set). */
static PyObject *build(PyObject *cls, PyObject *names, PyObject **values, Py_ssize_t k)
{
    PyObject *obj = NULL;
    for (Py_ssize_t i = 0; i < k; i++)
        if (!values[i]) goto done;
    obj = PyBaseObject_Type.tp_new((PyTypeObject *)cls, empty_tuple, NULL);
    if (!obj) goto done;
    for (Py_ssize_t i = 0; i < k; i++)
        if (PyObject_GenericSetAttr(obj, PyTuple_GET_ITEM(names, i), values[i]) < 0) {
            Py_CLEAR(obj);
            goto done;
        }
done:
    for (Py_ssize_t i = 0; i < k; i++) Py_XDECREF(values[i]);
    return obj;
}

/* The history buffer's first 3k doubles (Python slicing: a negative k counts from the end) as a tuple
 * of (F, |g|, radius) tuples, an incomplete last row dropped (c_marshal.read_result). */
static PyObject *history_tuple(const double *h, Py_ssize_t hl, Py_ssize_t k3)
{
    Py_ssize_t len = k3 < 0 ? (hl + k3 > 0 ? hl + k3 : 0) : (k3 < hl ? k3 : hl);
    Py_ssize_t rows = len / 3;
    PyObject *out = PyTuple_New(rows);
    if (!out) return NULL;
    for (Py_ssize_t r = 0; r < rows; r++) {
        PyObject *row = PyTuple_New(3);
        if (!row) { Py_DECREF(out); return NULL; }
        for (int c = 0; c < 3; c++) {
            PyObject *f = PyFloat_FromDouble(h[3 * r + c]);
            if (!f) { Py_DECREF(row); Py_DECREF(out); return NULL; }
            PyTuple_SET_ITEM(row, c, f);
        }
        PyTuple_SET_ITEM(out, r, row);
    }
    return out;
}

static int res_int(const Caller *c, int field)
{
    int v;
    memcpy(&v, c->res + c->off[field], sizeof v);
    return v;
}

static const double *res_doubles(const Caller *c, int field) { return (const double *)(c->res + c->off[field]); }

/* c_marshal.read_result on this Caller's struct: the NewtonResult, or NULL with the error set. */
static PyObject *newton_result(Caller *c, int rc)
{
    if (rc < 0) {
        const char *msg = c->res + c->off[O_MSG];
        PyObject *r = PyObject_CallFunction(on_error, "iy#", rc, msg, (Py_ssize_t)strnlen(msg, MESSAGE_LENGTH));
        if (r) { /* on_error raises; a return is a bug of the caller */
            Py_DECREF(r);
            PyErr_SetString(PyExc_SystemError, "nec_c_extension: on_error returned");
        }
        return NULL;
    }
    int m = c->m, d = c->d, status = res_int(c, O_STATUS);
    double value = *res_doubles(c, O_VALUE);
    if (status < 0 || status >= PyTuple_GET_SIZE(statuses)) {
        PyObject *key = PyLong_FromLong(status);
        if (key) { PyErr_SetObject(PyExc_KeyError, key); Py_DECREF(key); }
        return NULL;
    }
    npy_intp sR[3] = {m - 1, 3, 3}, sp[2] = {m - 1, 3}, sg[1] = {d}, sH[2] = {d, d};
    const double *R = res_doubles(c, O_R), *p = res_doubles(c, O_P);
    PyObject *aR = new_array(3, sR, R), *ap = new_array(2, sp, p);
    if (!aR || !ap) { Py_XDECREF(aR); Py_XDECREF(ap); return NULL; }
    PyObject *motion;
    /* a finite value: the motion was evaluated, a non-finite entry would have made it NaN */
    if (isfinite(value) || (finite_all(R, 9 * (m - 1)) && finite_all(p, 3 * (m - 1)))) {
        PyObject *mv[2] = {aR, ap};
        motion = build(motion_type, motion_names, mv, 2);
    } else {
        motion = PyObject_CallFunctionObjArgs(motion_type, aR, ap, NULL); /* raises InputError naming it */
        Py_DECREF(aR);
        Py_DECREF(ap);
    }
    if (!motion) return NULL;
    PyObject *eigen;
    if (res_int(c, O_EIGV)) {
        PyObject *lam = new_array(1, sg, res_doubles(c, O_LAM)), *Q = new_array(2, sH, res_doubles(c, O_Q));
        eigen = (lam && Q) ? PyTuple_Pack(2, lam, Q) : NULL;
        Py_XDECREF(lam);
        Py_XDECREF(Q);
    } else {
        eigen = Py_NewRef(Py_None);
    }
    PyObject *v[8] = {motion, PyFloat_FromDouble(value), new_array(1, sg, res_doubles(c, O_G)),
                      new_array(2, sH, res_doubles(c, O_H)), PyLong_FromLong(res_int(c, O_ITER)),
                      Py_NewRef(PyTuple_GET_ITEM(statuses, status)),
                      history_tuple(c->history, c->hl, 3 * (Py_ssize_t)res_int(c, O_HLEN)), eigen};
    return build(result_type, result_names, v, 8);
}

/* Projection(np.ascontiguousarray(points.T), terms, info.iterations, info.stuck == 0, info.stuck) */
static PyObject *projection(Caller *c, PyObject *terms, const double *points, const corrected_info *info)
{
    int n = c->n, w = 3 * c->m;
    npy_intp s[2] = {w, n};
    PyObject *P = PyArray_SimpleNew(2, s, NPY_DOUBLE);
    if (!P) { Py_DECREF(terms); return NULL; }
    double *T = (double *)PyArray_DATA((PyArrayObject *)P);
    for (int i = 0; i < n; i++)
        for (int j = 0; j < w; j++) T[(size_t)j * n + i] = points[(size_t)i * w + j];
    PyObject *v[6] = {P, terms, PyLong_FromLong(info->iterations), PyBool_FromLong(info->stuck == 0),
                      PyLong_FromLong(info->stuck), Py_NewRef(chart_default)};
    return build(projection_type, projection_names, v, 6);
}

#endif
