/* Fuzz driver for a generated flatnr controller (compiled by tests/test_fuzz.py with
 * -fsanitize=address,undefined; CTRL is the model name, CTRL_UPPER its upper case, CTRL_HEADER its
 * header and FUZZ_POINTS a header of regular points of the model's region: fuzz_x, fuzz_u and the
 * tracked outputs fuzz_y there, FUZZ_NPTS of each).
 *
 * One random sequence of operations on two controller instances:
 *   - steps from regular points (a region point plus a little noise, the reference near its output)
 *     or with hostile entries (NaN, +-Inf, 1e300, 1e150, 1e13, denormals, -0);
 *   - the params struct perturbed (any field: model parameters, alpha, horizon, dt, umin, umax;
 *     hostile, negative, crossed or narrow bounds that make the input saturate) and restored;
 *   - reset (init) with regular or hostile u0; set_state with the current z or a hostile one;
 *   - direct writes into the public z and u0 fields (a caller's corruption).
 * After every operation the documented contract is checked against this file's own model of it:
 *   - u is finite at EVERY status, and the status is one of 0..6;
 *   - invalid parameters give INVALID_PARAMS (6) and the held input; valid ones never give 6;
 *   - an x or ref entry beyond MAX_MAGNITUDE gives NONFINITE_INPUT (1) and the held input;
 *   - OK (0) and SATURATED (5): u inside [umin, umax] and the controller state's last NU
 *     entries equal to u;
 *   - statuses 1-4: u is the held input (the last applied one, the safe input when that is not
 *     finite, clipped to the bounds) and the controller state is unchanged;
 *   - init and set_state return what the header says and refuse non-finite values;
 *   - no heap allocation inside the step (malloc/calloc/realloc are wrapped);
 *   - the instances do not interfere: instance B replays A's operations one behind and must
 *     reproduce A's results bit for bit.
 * Prints "ok N" and the count of each status, exits 0; or prints the first failure and exits 1. */
#include <math.h>
#include <stddef.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include CTRL_HEADER
#include FUZZ_POINTS

#define CAT2(a, b) a##b
#define CAT(a, b) CAT2(a, b)
#define T_ CAT(CTRL, _t)
#define P_ CAT(CTRL, _params_t)
#define F_(suffix) CAT(CTRL, suffix)
#define NX CAT(CTRL_UPPER, _NX)
#define NU CAT(CTRL_UPPER, _NU)
#define NY CAT(CTRL_UPPER, _NY)
#define NREF CAT(CTRL_UPPER, _NREF)
#define NZ CAT(CTRL_UPPER, _NZ)
#define NPAR CAT(CTRL_UPPER, _NP)
#define MAXMAG CAT(CTRL_UPPER, _MAX_MAGNITUDE)

void* __real_malloc(size_t n);
void* __real_calloc(size_t n, size_t m);
void* __real_realloc(void* p, size_t n);
static long allocations = 0;
static int counting = 0;
void* __wrap_malloc(size_t n) { if (counting) ++allocations; return __real_malloc(n); }
void* __wrap_calloc(size_t n, size_t m) { if (counting) ++allocations; return __real_calloc(n, m); }
void* __wrap_realloc(void* p, size_t n) { if (counting) ++allocations; return __real_realloc(p, n); }

static unsigned long long rng = 88172645463325252ULL;
static unsigned long long next(void) { rng ^= rng << 13; rng ^= rng >> 7; rng ^= rng << 17; return rng; }
static double uniform(void) { return (double)(next() >> 11) / 9007199254740992.0; }
static int chance(int per_mille) { return (int)(next() % 1000) < per_mille; }

static double hostile(void) {
    switch (next() % 12) {
        case 0: return NAN;
        case 1: return INFINITY;
        case 2: return -INFINITY;
        case 3: return 1e300 * (2.0 * uniform() - 1.0);
        case 4: return 4.9e-324 * (double)(next() % 8);
        case 5: return -0.0;
        case 6: return 1e-310;
        case 7: return 1e150;
        case 8: return -1e150;
        case 9: return 1.5 * MAXMAG;
        case 10: return -(1.0 + 1e-15) * MAXMAG;
        default: return 0.0;
    }
}

/* ------------------------------------------------------------------ the contract, modelled here */
static int in_range(const double* v, int n) {
    for (int i = 0; i < n; ++i) if (!(fabs(v[i]) <= MAXMAG)) return 0;
    return 1;
}

static int params_valid(const P_* p) {
    const double* model = (const double*) p;          /* the model parameters come first */
    for (int i = 0; i < (int) (offsetof(P_, alpha) / sizeof(double)); ++i) if (!isfinite(model[i])) return 0;
    for (int i = 0; i < NY; ++i) if (!(isfinite(p->alpha[i]) && p->alpha[i] > 0)) return 0;
    if (!(isfinite(p->horizon) && p->horizon > 0 && isfinite(p->dt) && p->dt > 0)) return 0;
    for (int i = 0; i < NU; ++i) {
        if (!(p->umin[i] <= p->umax[i] && p->umin[i] < INFINITY && p->umax[i] > -INFINITY)) return 0;
    }
    return 1;
}

static void hold_bounds(const P_* p, int i, double* lo, double* hi) {
    *lo = (p->umin[i] < INFINITY) ? p->umin[i] : -INFINITY;
    *hi = (p->umax[i] > -INFINITY) ? p->umax[i] : INFINITY;
    if (!(*lo <= *hi)) { *lo = -INFINITY; *hi = INFINITY; }
}

static double clip(double v, double lo, double hi) { return v < lo ? lo : (v > hi ? hi : v); }

static double safe_input(double lo, double hi) {
    if (isfinite(lo) && isfinite(hi)) return 0.5 * lo + 0.5 * hi;
    return clip(0.0, lo, hi);
}

static void held(const P_* p, const double* last, double* out) {
    for (int i = 0; i < NU; ++i) {
        double lo, hi;
        hold_bounds(p, i, &lo, &hi);
        out[i] = clip(fabs(last[i]) <= MAXMAG ? last[i] : safe_input(lo, hi), lo, hi);
    }
}

/* ------------------------------------------------------------------ operations */
enum { OP_STEP, OP_RESET, OP_SET_Z, OP_PARAMS, OP_POKE_Z, OP_POKE_U0 };
typedef struct {
    int kind, index;
    double x[NX], ref[NREF], vec[NZ > NU ? NZ : NU], value;
    P_ params;
} op_t;
typedef struct { int status; double u[NU]; } result_t;

static int same(const result_t* x, const result_t* y) {
    return x->status == y->status && memcmp(x->u, y->u, sizeof x->u) == 0;
}

static P_ defaults;

static void regular_point(op_t* op) {
    int j = (int) (next() % FUZZ_NPTS);
    for (int i = 0; i < NX; ++i) op->x[i] = fuzz_x[j][i] * (1.0 + 1e-3 * (2.0 * uniform() - 1.0));
    for (int i = 0; i < NREF; ++i) {
        op->ref[i] = i < NY ? fuzz_y[j][i] + 0.05 * (2.0 * uniform() - 1.0) * (1.0 + fabs(fuzz_y[j][i]))
                            : 0.1 * (2.0 * uniform() - 1.0);
    }
    if (chance(100)) op->x[next() % NX] = hostile();
    if (chance(50)) op->ref[next() % NREF] = hostile();
}

static void random_op(op_t* op, const T_* a) {
    memset(op, 0, sizeof *op);
    op->kind = OP_STEP;
    if (chance(30)) {                                   /* the params struct */
        op->kind = OP_PARAMS;
        op->params = defaults;
        if (chance(700)) return;                        /* back to valid defaults */
        op->params = a->params;
        double* field = NULL;
        int j = (int) (next() % FUZZ_NPTS), i = (int) (next() % NU);
        switch (next() % 7) {
            case 0: if (NPAR > 0) field = ((double*) &op->params) + next() % (NPAR > 0 ? NPAR : 1); break;
            case 1: field = &op->params.alpha[next() % NY]; break;
            case 2: field = &op->params.horizon; break;
            case 3: field = &op->params.dt; break;
            case 4: field = &op->params.umin[i]; break;
            case 5: field = &op->params.umax[i]; break;
            default:                                    /* narrow valid bounds around a regular input */
                op->params.umin[i] = fuzz_u[j][i] - 0.05 * uniform();
                op->params.umax[i] = fuzz_u[j][i] + 0.05 * uniform();
                return;
        }
        if (field) *field = chance(500) ? hostile() : (chance(500) ? -uniform() : 0.5 * *field * (1.0 + uniform()));
        return;
    }
    if (chance(20)) {                                   /* reset with u0 */
        int j = (int) (next() % FUZZ_NPTS);
        op->kind = OP_RESET;
        for (int i = 0; i < NU; ++i) op->vec[i] = fuzz_u[j][i];
        if (chance(300)) op->vec[next() % NU] = hostile();
        return;
    }
    if (chance(20)) {                                   /* set_state with the current or a hostile z */
        op->kind = OP_SET_Z;
        if (!F_(_get_state)(a, op->vec)) memcpy(op->vec, a->z, sizeof a->z);
        if (chance(400)) op->vec[next() % NZ] = hostile();
        return;
    }
    if (chance(15)) { op->kind = OP_POKE_Z; op->index = (int) (next() % NZ); op->value = hostile(); return; }
    if (chance(15)) { op->kind = OP_POKE_U0; op->index = (int) (next() % NU); op->value = hostile(); return; }
    regular_point(op);
}

static result_t apply(T_* c, const op_t* op, int count) {
    result_t r;
    memset(&r, 0, sizeof r);
    switch (op->kind) {
        case OP_STEP:
            counting = count;
            r.status = F_(_step)(c, op->x, op->ref, r.u);
            counting = 0;
            break;
        case OP_RESET: {
            P_ p = c->params;                           /* init clears the controller, params included */
            r.status = F_(_init)(c, &p, op->vec);
            break;
        }
        case OP_SET_Z: r.status = F_(_set_state)(c, op->vec); break;
        case OP_PARAMS: c->params = op->params; break;
        case OP_POKE_Z: c->z[op->index] = op->value; break;
        default: c->u0[op->index] = op->value; break;
    }
    return r;
}

#define FAIL(...) do { printf(__VA_ARGS__); printf(" (operation %ld)\n", k); return 1; } while (0)

int main(int argc, char** argv) {
    long n = argc > 1 ? atol(argv[1]) : 1000000, counts[7] = { 0 };
    static T_ a, b;
    static op_t op, prev;
    double last[NU], z_before[NZ], z_after[NZ], expect[NU];
    int initialised = 0, have_prev = 0;
    result_t ra, rb, prev_result;
    long k = -1;
    F_(_default_params)(&defaults);
    for (int i = 0; i < NU; ++i) last[i] = fuzz_u[0][i];
    if (F_(_init)(&a, &defaults, fuzz_u[0]) != 0 || F_(_init)(&b, &defaults, fuzz_u[0]) != 0) FAIL("init failed");
    memset(&prev_result, 0, sizeof prev_result);
    for (k = 0; k < n; ++k) {
        random_op(&op, &a);
        int got_before = F_(_get_state)(&a, z_before), valid = params_valid(&a.params);
        ra = apply(&a, &op, 1);
        if (allocations) FAIL("heap allocation in the step");
        int got_after = F_(_get_state)(&a, z_after), s = ra.status;
        switch (op.kind) {
            case OP_STEP:
                if (s < 0 || s > 6) FAIL("status %d is not a documented code", s);
                for (int i = 0; i < NU; ++i) if (!isfinite(ra.u[i])) FAIL("non-finite u[%d] = %g (status %d)", i, ra.u[i], s);
                ++counts[s];
                held(&a.params, last, expect);
                if (!valid) {
                    if (s != 6) FAIL("invalid parameters gave status %d, not 6", s);
                } else if (s == 6) {
                    FAIL("valid parameters gave status 6");
                } else if (!in_range(op.x, NX) || !in_range(op.ref, NREF)) {
                    if (s != 1) FAIL("an x or ref entry beyond MAX_MAGNITUDE gave status %d, not 1", s);
                }
                if (s == 0 || s == 5) {
                    for (int i = 0; i < NU; ++i) {
                        if (!(ra.u[i] >= a.params.umin[i] && ra.u[i] <= a.params.umax[i]))
                            FAIL("status %d: u[%d] = %.17g outside [%g, %g]", s, i, ra.u[i], a.params.umin[i], a.params.umax[i]);
                    }
                    if (!got_after || memcmp(z_after + (NZ - NU), ra.u, sizeof ra.u) != 0)
                        FAIL("status %d: the controller state does not hold the applied input", s);
                    memcpy(last, ra.u, sizeof last);
                    initialised = 1;
                } else {
                    for (int i = 0; i < NU; ++i) {
                        if (ra.u[i] != expect[i])           /* numerically: fmin/fmax may give -0 for 0 */
                            FAIL("status %d: u[%d] = %.17g, expected the held %.17g", s, i, ra.u[i], expect[i]);
                    }
                    if (got_before != got_after || (got_after && memcmp(z_before, z_after, sizeof z_after) != 0))
                        FAIL("status %d changed the controller state", s);
                }
                break;
            case OP_RESET: {
                int bad = !in_range(op.vec, NU), want = !valid ? 6 : (bad ? 1 : 0);
                if (s != want) FAIL("init returned %d, expected %d", s, want);
                for (int i = 0; i < NU; ++i) {
                    double lo, hi;
                    hold_bounds(&a.params, i, &lo, &hi);
                    last[i] = fabs(op.vec[i]) <= MAXMAG ? op.vec[i] : safe_input(lo, hi);
                }
                initialised = 0;
                if (got_after) FAIL("init left the controller initialised");
                break;
            }
            case OP_SET_Z:
                if (s != (in_range(op.vec, NZ) ? 0 : 1)) FAIL("set_state returned %d", s);
                if (s == 0) {
                    memcpy(last, op.vec + (NZ - NU), sizeof last);
                    initialised = 1;
                } else if (got_before != got_after || (got_after && memcmp(z_before, z_after, sizeof z_after) != 0)) {
                    FAIL("a refused set_state changed the controller state");
                }
                break;
            case OP_POKE_Z:
                if (initialised && op.index >= NZ - NU) last[op.index - (NZ - NU)] = op.value;
                break;
            case OP_POKE_U0:
                if (!initialised) last[op.index] = op.value;
                break;
            default:
                break;
        }
        if (have_prev) {                 /* B replays A's previous operation: the same result, bit for bit */
            rb = apply(&b, &prev, 0);
            if (!same(&rb, &prev_result)) FAIL("instance B differs from A: they interfere");
        }
        prev = op;
        prev_result = ra;
        have_prev = 1;
    }
    rb = apply(&b, &prev, 0);
    if (!same(&rb, &prev_result)) FAIL("instance B differs from A: they interfere");
    int ga = F_(_get_state)(&a, z_before), gb = F_(_get_state)(&b, z_after);
    if (ga != gb || (ga && memcmp(z_before, z_after, sizeof z_after) != 0)) FAIL("instances interfere");
    printf("ok %ld\n", n);
    printf("status %ld %ld %ld %ld %ld %ld %ld\n", counts[0], counts[1], counts[2], counts[3], counts[4], counts[5],
           counts[6]);
    return 0;
}
