/*
 * c_extension.c: the CPython extension around the C Newton entry points (nec_newton,
 * nec_corrected_newton_path, nec_corrected_newton_terms), one compiled call in place of the ctypes
 * path of nec_casadi.backends.generated_c.solve_c and generated_corrected._newton (docs/codegen.md,
 * "The CPython extension").
 *
 * One generic module for every number of views: a Caller is made per Plan (c_marshal.Plan: one
 * thread, one shape and options) from the entry point's address in the already loaded solver library
 * (ctypes.cast(fn, c_void_p).value: no second copy of the library), the workspace's addresses
 * (c_marshal.Workspace), the options struct's address and the offsets of nec_result's fields (the
 * ctypes mirror c_abi.result_type(m), the same layout the ctypes path reads).  Caller.run reads the
 * arrays in place when they are float64, C-contiguous and of the exact shapes (else it
 * returns NotImplemented and the Python conversion path loads the workspace and raises the one-line
 * InputError as before; Caller.loaded then calls on the loaded workspace), calls the entry point with
 * the GIL released, and builds the NewtonResult (and the Projection) as the Python path does:
 * object.__new__ and the instance attributes set in the dataclass's field order, as object.__setattr__
 * does for a frozen dataclass (c_extension.py checks the fields and that no __post_init__ is skipped);
 * those objects are built in c_extension_results.h, included here (one translation unit).
 *
 * References: codegen/templates/nec_solver.h (the entry points, nec_result), paper Section 5.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#define NPY_NO_DEPRECATED_API NPY_1_7_API_VERSION
#include <numpy/arrayobject.h>

#include <math.h>
#include <stdint.h>
#include <string.h>

typedef int (*newton_fn)(int, const double *, const double *, const int *, const double *, const double *,
                         const double *, const void *, void *, double *);
typedef int (*path_fn)(int, const double *, const double *, const int *, const double *, const double *,
                       const double *, const void *, int, void *, double *);
typedef int (*terms_fn)(int, const double *, const double *, const int *, const double *, const double *,
                        const double *, const void *, int, void *, double *, double *, double *, void *);

enum { KIND_FN = 0, KIND_PATH = 1, KIND_TERMS = 2 };
/* the fields of nec_result whose offsets the Caller is given, in this order, then sizeof(nec_result) */
enum { O_R, O_P, O_VALUE, O_G, O_H, O_ITER, O_STATUS, O_HLEN, O_MSG, O_EIGV, O_LAM, O_Q, O_SIZE, O_COUNT };
#define MESSAGE_LENGTH 160

typedef struct { int stuck, iterations, singular; } corrected_info; /* nec_corrected_info */

/* What configure() was given: the classes, the field names (interned, in field order), the statuses. */
static PyObject *motion_type, *result_type, *projection_type, *statuses, *on_error, *chart_default;
static PyObject *motion_names, *result_names, *projection_names; /* tuples of str */
static PyObject *empty_tuple;

typedef struct {
    PyObject_HEAD
    int kind, n, m, d, code, check_finite;
    void *entry;
    const void *opt;
    double *x, *D, *mask, *R, *p, *history;
    Py_ssize_t hl; /* doubles of the history buffer */
    Py_ssize_t off[O_COUNT];
    char *res;     /* this Caller's nec_result (one thread uses a Plan) */
    PyObject *keep; /* the objects the addresses point into */
} Caller;

/* _zero_non_finite of generated_c: zero the non-finite entries; 1 when there were any. */
static int zero_non_finite(double *a, Py_ssize_t k)
{
    int any = 0;
    for (Py_ssize_t i = 0; i < k; i++)
        if (!isfinite(a[i])) { a[i] = 0.0; any = 1; }
    return any;
}

/* A float64 array of exactly this shape, C-contiguous, aligned and native: its data, else NULL. */
static const double *exact(PyObject *a, int nd, const npy_intp *shape)
{
    if (!PyArray_CheckExact(a)) return NULL;
    PyArrayObject *arr = (PyArrayObject *)a;
    if (PyArray_TYPE(arr) != NPY_DOUBLE || PyArray_NDIM(arr) != nd || !PyArray_ISCARRAY_RO(arr)
        || !PyArray_ISNOTSWAPPED(arr))
        return NULL;
    for (int i = 0; i < nd; i++)
        if (PyArray_DIMS(arr)[i] != shape[i]) return NULL;
    return (const double *)PyArray_DATA(arr);
}

#include "c_extension_results.h"

/* The inputs of one call: the workspace's (loaded by the Python path), or the caller's arrays read in place. */
typedef struct { const double *x, *D, *mask, *R, *p; } inputs;

/* The entry point on the inputs, then the result; vis: NULL or the (n, m) int32 visibility.  x is changed only
 * in the workspace: a call that zeroes entries (unseen or non-finite observations) copies x there first. */
static PyObject *call_on(Caller *c, const inputs *in, const int *vis)
{
    Py_ssize_t nx = (Py_ssize_t)3 * c->m * c->n;
    memset(c->res, 0, (size_t)c->off[O_SIZE]); /* as a fresh ctypes struct */
    if (c->kind == KIND_FN) {
        newton_fn f = (newton_fn)c->entry;
        const double *x = in->x;
        int rc;
        Py_BEGIN_ALLOW_THREADS
        if (vis) { /* unseen observations: not read, zeroed */
            if (x != c->x) memcpy(c->x, x, sizeof(double) * (size_t)nx);
            x = c->x;
            zero_non_finite(c->x, nx);
        }
        rc = f(c->n, x, in->D, vis, in->mask, in->R, in->p, c->opt, c->res, c->history);
        if (rc >= 0 && !isfinite(*res_doubles(c, O_VALUE))) { /* a non-finite x: zeroed as unseen, once more */
            if (x != c->x) memcpy(c->x, x, sizeof(double) * (size_t)nx);
            if (zero_non_finite(c->x, nx))
                rc = f(c->n, c->x, in->D, vis, in->mask, in->R, in->p, c->opt, c->res, c->history);
        }
        Py_END_ALLOW_THREADS
        return newton_result(c, rc);
    }
    if (c->kind == KIND_PATH) {
        path_fn f = (path_fn)c->entry;
        int rc;
        Py_BEGIN_ALLOW_THREADS
        rc = f(c->n, in->x, in->D, NULL, in->mask, in->R, in->p, c->opt, c->code, c->res, c->history);
        Py_END_ALLOW_THREADS
        return newton_result(c, rc);
    }
    npy_intp st[1] = {c->n};
    PyObject *t = PyArray_SimpleNew(1, st, NPY_DOUBLE);
    double *pts = (double *)PyMem_Malloc(sizeof(double) * (size_t)(nx > 0 ? nx : 1));
    if (!t || !pts) {
        Py_XDECREF(t);
        PyMem_Free(pts);
        return PyErr_NoMemory();
    }
    corrected_info info = {0, 0, 0};
    terms_fn f = (terms_fn)c->entry;
    double *tt = (double *)PyArray_DATA((PyArrayObject *)t);
    int rc;
    Py_BEGIN_ALLOW_THREADS
    rc = f(c->n, in->x, in->D, NULL, in->mask, in->R, in->p, c->opt, c->code, c->res, c->history, tt, pts, &info);
    Py_END_ALLOW_THREADS
    PyObject *result = newton_result(c, rc), *proj = NULL, *out = NULL;
    if (result) proj = projection(c, t, pts, &info);
    else Py_DECREF(t);
    PyMem_Free(pts);
    if (proj) out = PyTuple_Pack(2, result, proj);
    Py_XDECREF(result);
    Py_XDECREF(proj);
    return out;
}

/* The visibility argument: None, or an int32 C-contiguous (n, m) array; 0 when it is neither. */
static int visibility(Caller *c, PyObject *const *args, Py_ssize_t nargs, Py_ssize_t at, const int **vis)
{
    *vis = NULL;
    if (nargs <= at || args[at] == Py_None) return 1;
    if (c->kind != KIND_FN || !PyArray_CheckExact(args[at])) return 0;
    PyArrayObject *a = (PyArrayObject *)args[at];
    if (PyArray_TYPE(a) != NPY_INT32 || PyArray_NDIM(a) != 2 || !PyArray_ISCARRAY_RO(a) || !PyArray_ISNOTSWAPPED(a)
        || PyArray_DIMS(a)[0] != c->n || PyArray_DIMS(a)[1] != c->m)
        return 0;
    *vis = (const int *)PyArray_DATA(a);
    return 1;
}

static PyObject *attribute_array(PyObject *obj, PyObject *name, int nd, const npy_intp *shape, const double **data)
{
    PyObject *a = PyObject_GetAttr(obj, name);
    if (!a) { PyErr_Clear(); return NULL; }
    *data = exact(a, nd, shape);
    if (!*data) { Py_DECREF(a); return NULL; }
    return a;
}

static PyObject *s_rotations, *s_translations;

PyDoc_STRVAR(run_doc, "run(x, D, mask, initial[, visible]): the Newton result (with the projection for the "
                      "terms entry), or NotImplemented when an input is not float64 C-contiguous of its exact "
                      "shape (the Python conversion path then loads the workspace: loaded()).");

static PyObject *Caller_run(Caller *c, PyObject *const *args, Py_ssize_t nargs)
{
    if (nargs < 4 || nargs > 5) {
        PyErr_SetString(PyExc_TypeError, "run(x, D, mask, initial[, visible])");
        return NULL;
    }
    int n = c->n, m = c->m;
    npy_intp sx[3] = {n, m, 3}, sD[3] = {m, 3, 3}, sw[2] = {n, 2 * m - 3}, sR[3] = {m - 1, 3, 3}, sp[2] = {m - 1, 3};
    const double *x = exact(args[0], 3, sx), *D = exact(args[1], 3, sD), *w = exact(args[2], 2, sw), *R, *p;
    const int *vis;
    if (!x || !D || !w || !visibility(c, args, nargs, 4, &vis)) Py_RETURN_NOTIMPLEMENTED;
    PyObject *aR = attribute_array(args[3], s_rotations, 3, sR, &R);
    if (!aR) Py_RETURN_NOTIMPLEMENTED;
    PyObject *ap = attribute_array(args[3], s_translations, 2, sp, &p);
    if (!ap) { Py_DECREF(aR); Py_RETURN_NOTIMPLEMENTED; }
    /* read in place (no copy into the workspace): the arguments and aR, ap are held until the call returns */
    inputs in = {x, D, w, R, p};
    PyObject *out;
    if (c->check_finite && !finite_all(x, (Py_ssize_t)3 * m * n))
        out = Py_NewRef(Py_NotImplemented); /* the Python path names it */
    else
        out = call_on(c, &in, vis);
    Py_DECREF(aR);
    Py_DECREF(ap);
    return out;
}

PyDoc_STRVAR(loaded_doc, "loaded([visible]): the Newton result on the workspace as loaded by the Python path.");

static PyObject *Caller_loaded(Caller *c, PyObject *const *args, Py_ssize_t nargs)
{
    const int *vis;
    if (nargs > 1) {
        PyErr_SetString(PyExc_TypeError, "loaded([visible])");
        return NULL;
    }
    if (!visibility(c, args, nargs, 0, &vis)) {
        PyErr_SetString(PyExc_TypeError, "visible must be None or an int32 C-contiguous (n, m) array");
        return NULL;
    }
    inputs in = {c->x, c->D, c->mask, c->R, c->p};
    return call_on(c, &in, vis);
}

static PyMethodDef Caller_methods[] = {
    {"run", (PyCFunction)(void (*)(void))Caller_run, METH_FASTCALL, run_doc},
    {"loaded", (PyCFunction)(void (*)(void))Caller_loaded, METH_FASTCALL, loaded_doc},
    {NULL, NULL, 0, NULL},
};

/* Caller(kind, entry, n, m, code, check_finite, opt, addresses, layout, keep) */
static int Caller_init(Caller *c, PyObject *args, PyObject *kwds)
{
    unsigned long long entry, opt;
    PyObject *addresses, *layout, *keep;
    if (kwds && PyDict_GET_SIZE(kwds)) {
        PyErr_SetString(PyExc_TypeError, "Caller takes positional arguments only");
        return -1;
    }
    if (!result_type) {
        PyErr_SetString(PyExc_RuntimeError, "nec_c_extension: configure() first");
        return -1;
    }
    if (!PyArg_ParseTuple(args, "iKiiiiKO!O!O", &c->kind, &entry, &c->n, &c->m, &c->code, &c->check_finite, &opt,
                          &PyTuple_Type, &addresses, &PyTuple_Type, &layout, &keep))
        return -1;
    if (c->kind < KIND_FN || c->kind > KIND_TERMS || !entry || !opt || c->n < 0 || c->m < 2
        || PyTuple_GET_SIZE(addresses) != 7 || PyTuple_GET_SIZE(layout) != O_COUNT) {
        PyErr_SetString(PyExc_ValueError, "Caller: bad kind, entry, shape, addresses (7) or layout");
        return -1;
    }
    unsigned long long a[7];
    for (int i = 0; i < 7; i++) {
        a[i] = PyLong_AsUnsignedLongLong(PyTuple_GET_ITEM(addresses, i));
        if (PyErr_Occurred()) return -1;
    }
    for (int i = 0; i < O_COUNT; i++) {
        c->off[i] = PyLong_AsSsize_t(PyTuple_GET_ITEM(layout, i));
        if (PyErr_Occurred()) return -1;
    }
    c->d = 6 * c->m - 7;
    c->entry = (void *)(uintptr_t)entry;
    c->opt = (const void *)(uintptr_t)opt;
    c->x = (double *)(uintptr_t)a[0];
    c->D = (double *)(uintptr_t)a[1];
    c->mask = (double *)(uintptr_t)a[2];
    c->R = (double *)(uintptr_t)a[3];
    c->p = (double *)(uintptr_t)a[4];
    c->history = (double *)(uintptr_t)a[5];
    c->hl = (Py_ssize_t)((a[6] - a[5]) / sizeof(double)); /* a[6]: the end of the workspace */
    PyMem_Free(c->res);
    c->res = (char *)PyMem_Malloc((size_t)c->off[O_SIZE]);
    if (!c->res) { PyErr_NoMemory(); return -1; }
    Py_XSETREF(c->keep, Py_NewRef(keep));
    return 0;
}

static void Caller_dealloc(Caller *c)
{
    PyMem_Free(c->res);
    Py_XDECREF(c->keep);
    Py_TYPE(c)->tp_free((PyObject *)c);
}

static PyTypeObject CallerType = {
    PyVarObject_HEAD_INIT(NULL, 0)
    .tp_name = "nec_c_extension.Caller",
    .tp_basicsize = sizeof(Caller),
    .tp_flags = Py_TPFLAGS_DEFAULT,
    .tp_doc = "One C Newton entry point on one workspace (a c_marshal.Plan's): run(), loaded().",
    .tp_methods = Caller_methods,
    .tp_init = (initproc)Caller_init,
    .tp_new = PyType_GenericNew,
    .tp_dealloc = (destructor)Caller_dealloc,
};

static int names_tuple(PyObject *t, Py_ssize_t k, PyObject **out)
{
    if (!PyTuple_Check(t) || PyTuple_GET_SIZE(t) != k) {
        PyErr_Format(PyExc_ValueError, "configure: expected a tuple of %zd field names", k);
        return 0;
    }
    for (Py_ssize_t i = 0; i < k; i++)
        if (!PyUnicode_Check(PyTuple_GET_ITEM(t, i))) {
            PyErr_SetString(PyExc_TypeError, "configure: field names must be str");
            return 0;
        }
    Py_XSETREF(*out, Py_NewRef(t));
    return 1;
}

PyDoc_STRVAR(configure_doc, "configure(Motion, motion_fields, NewtonResult, result_fields, Projection, "
                            "projection_fields, chart_default, statuses, on_error): the classes the results "
                            "are built as, their field names in field order, the Status of each C code and the "
                            "callable raising the InputError of an error code: on_error(rc, message bytes).");

static PyObject *configure(PyObject *self, PyObject *args)
{
    PyObject *mt, *mn, *rt, *rn, *pt, *pn, *cd, *st, *oe;
    if (!PyArg_ParseTuple(args, "O!OO!OO!OOO!O", &PyType_Type, &mt, &mn, &PyType_Type, &rt, &rn, &PyType_Type, &pt,
                          &pn, &cd, &PyTuple_Type, &st, &oe))
        return NULL;
    if (!names_tuple(mn, 2, &motion_names) || !names_tuple(rn, 8, &result_names)
        || !names_tuple(pn, 6, &projection_names))
        return NULL;
    Py_XSETREF(motion_type, Py_NewRef(mt));
    Py_XSETREF(result_type, Py_NewRef(rt));
    Py_XSETREF(projection_type, Py_NewRef(pt));
    Py_XSETREF(chart_default, Py_NewRef(cd));
    Py_XSETREF(statuses, Py_NewRef(st));
    Py_XSETREF(on_error, Py_NewRef(oe));
    Py_RETURN_NONE;
}

static PyMethodDef module_methods[] = {
    {"configure", configure, METH_VARARGS, configure_doc},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT, "nec_c_extension",
    "The C Newton entry points as one compiled call (nec_casadi.backends.c_extension).", -1, module_methods,
};

PyMODINIT_FUNC PyInit_nec_c_extension(void)
{
    import_array();
    if (PyType_Ready(&CallerType) < 0) return NULL;
    empty_tuple = PyTuple_New(0);
    s_rotations = PyUnicode_InternFromString("rotations");
    s_translations = PyUnicode_InternFromString("translations");
    if (!empty_tuple || !s_rotations || !s_translations) return NULL;
    PyObject *mod = PyModule_Create(&module);
    if (!mod) return NULL;
    Py_INCREF(&CallerType);
    if (PyModule_AddObject(mod, "Caller", (PyObject *)&CallerType) < 0) {
        Py_DECREF(&CallerType);
        Py_DECREF(mod);
        return NULL;
    }
    return mod;
}
