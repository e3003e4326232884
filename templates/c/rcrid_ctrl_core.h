/*
 * rcrid_ctrl_core.h -- the controller step algorithm of rcrid (fixed source, not generated).
 *
 * This file is copied verbatim next to every generated controller and is included exactly
 * once, at the end of the generated NAME.c, which defines before the #include:
 *
 *   types     rc_real_t (float or double), rc_inst_t (= NAME_t), rc_status_t (= NAME_status_t)
 *   sizes     rc_nx, rc_nx_dim, rc_nm, rc_np (static const uint32_t loop bounds)
 *   tables    rc_AT[RC_NX_DIM][RC_NX_DIM] transposed delta-operator matrix (A upper
 *                                         quasi-triangular: rc_AT lower)
 *             rc_BT, rc_LT                transposed input and anti-windup matrices
 *             rc_C, rc_D                  output and feedthrough matrices (row-major)
 *             rc_P[rc_nx_dim][rc_np]      right inverse of C (bumpless re-initialization)
 *             rc_u_min, rc_u_max, rc_u_safe [rc_np]   actuator limits and safe output
 *             rc_e_max[rc_nm]             plausibility limit of each error e = r - y
 *             rc_ts, rc_x_max, rc_real_max, rc_zero, rc_one   sample time, state guard,
 *                                         largest finite value, 0 and 1 (all rc_real_t)
 *             rc_hold                     fault_hold_samples (uint32_t)
 *   macros    RC_MAGIC (uint32_t marker of an initialized instance), RC_FAULT_* bits,
 *             RC_NM_DIM, RC_NP_DIM (array dimensions, >= 1), RC_NX_DIM (state array
 *             dimension: a multiple of 4, >= 4; the states beyond rc_nx are zero padding
 *             with zero rows and columns in every table, so they stay exactly 0)
 *
 * All functions are static: several controllers coexist in one program, each with its own
 * copy of this algorithm bound to its own tables. Every operation is in rc_real_t, so the
 * float build contains no double arithmetic (checked with -Wdouble-promotion -Werror).
 *
 * MISRA C:2012 (cppcheck misra addon, tests/test_cmisra.py): no findings in this file.
 * The deviations of the generated NAME.c / NAME.h are documented where they occur
 * (inline suppression comments of cppcheck, each with its reason):
 *   Rule 20.1 (advisory): this file is included after the tables of NAME.c, by design --
 *     the tables are the only generated part; the algorithm is reviewed once, here.
 *   Rule 8.9 (advisory): the tables stay at file scope, apart from the algorithm.
 *   Rule 8.7 (advisory): NAME_init/reset/clear_faults/step have external linkage: they
 *     are the API, called from the application's translation units.
 */

/* |v| <= lim, false for NaN (every comparison with NaN is false) */
static uint8_t rc_in_range(rc_real_t v, rc_real_t lim)
{
    return ((v <= lim) && (v >= -lim)) ? (uint8_t)1u : (uint8_t)0u;
}

static void rc_reset(rc_inst_t *c)
{
    if (c != NULL) {
        uint32_t i;
        for (i = 0u; i < rc_nx_dim; ++i) {
            c->x[i] = rc_zero;
            c->xc[i] = rc_zero;
        }
        for (i = 0u; i < rc_np; ++i) {
            c->u_hold[i] = rc_u_safe[i];
        }
        c->fault_latch = 0u;
        c->fault_count = 0u;
        c->fault_run = 0u;
        c->sat_count = 0u;
        c->reinit = (uint8_t)0u;
        c->magic = RC_MAGIC;
    }
}

static uint32_t rc_inc(uint32_t v)
{
    return (v < 0xFFFFFFFFu) ? (v + 1u) : v;
}

/* safe outputs and an argument fault, for calls that cannot use the instance */
static void rc_arg_fault(rc_real_t u[], rc_status_t *st, uint32_t bits)
{
    uint32_t i;
    if (u != NULL) {
        for (i = 0u; i < rc_np; ++i) {
            u[i] = rc_u_safe[i];
        }
    }
    if (st != NULL) {
        st->fault = bits;
        st->latched = bits;
        st->count = 0u;
        st->safe = (uint8_t)1u;
        for (i = 0u; i < rc_np; ++i) {
            st->saturated[i] = (uint8_t)0u;
        }
    }
}

/* bumpless re-initialization: the state x = P (u_hold - D e) makes C x + D e = u_hold */
static void rc_reinit(rc_inst_t *c, const rc_real_t e[])
{
    rc_real_t w[RC_NP_DIM];
    uint32_t i;
    uint32_t j;
    for (i = 0u; i < rc_np; ++i) {
        rc_real_t acc = c->u_hold[i];
        for (j = 0u; j < rc_nm; ++j) {
            acc -= rc_D[i][j] * e[j];
        }
        w[i] = acc;
    }
    for (i = 0u; i < rc_nx; ++i) {
        rc_real_t acc = rc_zero;
        for (j = 0u; j < rc_np; ++j) {
            acc += rc_P[i][j] * w[j];
        }
        c->x[i] = rc_in_range(acc, rc_x_max) ? acc : rc_zero;
        c->xc[i] = rc_zero;
    }
    c->reinit = (uint8_t)0u;
}

/* one step of an initialized instance with a valid output array (see rc_step)
 *
 * Speed (benchmarks/bench_cstep.py): the checks of a good step are branch-free (a real
 * flag "bad" set to 1 by a select, so the loops vectorize) and their rare fault path
 * classifies afterwards; the state update runs over blocks of four states with four
 * accumulators in registers, starting at the first column the quasi-triangular A can
 * occupy in the block. */
static void rc_step_valid(rc_inst_t *c, const rc_real_t r[], const rc_real_t y[],
                          rc_real_t u[], rc_status_t *st)
{
    rc_real_t e[RC_NM_DIM];
    rc_real_t us[RC_NP_DIM];
    rc_real_t du[RC_NP_DIM];
    rc_real_t xn[RC_NX_DIM];
    rc_real_t cn[RC_NX_DIM];
    uint8_t sat[RC_NP_DIM];
    uint32_t fault = RC_FAULT_NONE;
    uint8_t any_sat = 0u;
    rc_real_t bad = rc_zero;
    uint32_t i;
    uint32_t j;

    for (i = 0u; i < rc_np; ++i) {
        sat[i] = 0u;
    }
    /* 1. error e = r - y: non-finite -> FAULT_INPUT, beyond e_max -> FAULT_RANGE
     *    (every comparison with NaN is false, so a NaN sets bad) */
    if ((r == NULL) || (y == NULL)) {
        fault = RC_FAULT_ARG;
    } else {
        for (i = 0u; i < rc_nm; ++i) {
            const rc_real_t ei = r[i] - y[i];
            e[i] = ei;
            bad = (ei <= rc_e_max[i]) ? bad : rc_one;
            bad = (ei >= -rc_e_max[i]) ? bad : rc_one;
        }
        if (bad != rc_zero) {
            for (i = 0u; i < rc_nm; ++i) {
                if (rc_in_range(e[i], rc_e_max[i]) == 0u) {
                    fault |= (rc_in_range(e[i], rc_real_max) != 0u) ? RC_FAULT_RANGE
                                                                    : RC_FAULT_INPUT;
                }
            }
        }
    }
    /* 2. after a state fault or the safe state: continue bumplessly from the held output */
    if ((fault == 0u) && (c->reinit != 0u)) {
        rc_reinit(c, e);
    }
    /* 3. unsaturated command v = C x + D e, clamp, anti-windup signal du = u - v */
    if (fault == 0u) {
        for (i = 0u; i < rc_np; ++i) {
            rc_real_t v = rc_zero;
            rc_real_t ui;
            for (j = 0u; j < rc_nx; ++j) {
                v += rc_C[i][j] * c->x[j];
            }
            for (j = 0u; j < rc_nm; ++j) {
                v += rc_D[i][j] * e[j];
            }
            if (rc_in_range(v, rc_x_max) == 0u) {
                fault |= RC_FAULT_STATE;
                v = rc_zero;
            }
            ui = v;
            sat[i] = 0u;
            if (v < rc_u_min[i]) {
                ui = rc_u_min[i];
                sat[i] = 1u;
            } else if (v > rc_u_max[i]) {
                ui = rc_u_max[i];
                sat[i] = 1u;
            } else {
                /* within the limits */
            }
            us[i] = ui;
            du[i] = ui - v;
            any_sat = (uint8_t)(any_sat | sat[i]);
        }
    }
    /* 4. delta-operator update x+ = x + Ts (A x + B e + L du), compensated (error-feedback)
     *    summation: cn carries the rounding error of the addition into the next sample.
     *    Four states at a time, one accumulator each. Row k of A is zero left of column
     *    k - 1 (upper quasi-triangular), so the block of rows i..i+3 starts at column i - 1.
     *    Each state's sum adds its terms in the order A (ascending column), B, L; the
     *    columns of the block left of a row's first non-zero add exact zeros. */
    if (fault == 0u) {
        for (i = 0u; i < RC_NX_DIM; i += 4u) {
            rc_real_t a0 = rc_zero;
            rc_real_t a1 = rc_zero;
            rc_real_t a2 = rc_zero;
            rc_real_t a3 = rc_zero;
            for (j = (i > 0u) ? (i - 1u) : 0u; j < rc_nx; ++j) {
                const rc_real_t xj = c->x[j];
                a0 += rc_AT[j][i] * xj;
                a1 += rc_AT[j][i + 1u] * xj;
                a2 += rc_AT[j][i + 2u] * xj;
                a3 += rc_AT[j][i + 3u] * xj;
            }
            for (j = 0u; j < rc_nm; ++j) {
                const rc_real_t ej = e[j];
                a0 += rc_BT[j][i] * ej;
                a1 += rc_BT[j][i + 1u] * ej;
                a2 += rc_BT[j][i + 2u] * ej;
                a3 += rc_BT[j][i + 3u] * ej;
            }
            if (any_sat != 0u) { /* u - v is exactly 0 otherwise */
                for (j = 0u; j < rc_np; ++j) {
                    const rc_real_t dj = du[j];
                    a0 += rc_LT[j][i] * dj;
                    a1 += rc_LT[j][i + 1u] * dj;
                    a2 += rc_LT[j][i + 2u] * dj;
                    a3 += rc_LT[j][i + 3u] * dj;
                }
            }
            xn[i] = a0;
            xn[i + 1u] = a1;
            xn[i + 2u] = a2;
            xn[i + 3u] = a3;
        }
        bad = rc_zero;
        for (i = 0u; i < RC_NX_DIM; ++i) {
            const rc_real_t d = (rc_ts * xn[i]) + c->xc[i];
            const rc_real_t s = c->x[i] + d;
            cn[i] = d - (s - c->x[i]);
            xn[i] = s;
            /* s finite and within the guard implies a finite cn */
            bad = (s <= rc_x_max) ? bad : rc_one;
            bad = (s >= -rc_x_max) ? bad : rc_one;
        }
        if (bad != rc_zero) {
            fault |= RC_FAULT_STATE;
        }
    }
    /* 5. commit only a completely good step; otherwise hold, then go to the safe output */
    if (fault == 0u) {
        for (i = 0u; i < rc_nx; ++i) {
            c->x[i] = xn[i];
            c->xc[i] = cn[i];
        }
        for (i = 0u; i < rc_np; ++i) {
            c->u_hold[i] = us[i];
        }
        c->fault_run = 0u;
        if (any_sat != 0u) {
            c->sat_count = rc_inc(c->sat_count);
        }
    } else {
        c->fault_latch |= fault;
        c->fault_count = rc_inc(c->fault_count);
        c->fault_run = rc_inc(c->fault_run);
        if ((fault & RC_FAULT_STATE) != 0u) {
            c->reinit = (uint8_t)1u;
        }
        if (c->fault_run > rc_hold) {
            for (i = 0u; i < rc_np; ++i) {
                c->u_hold[i] = rc_u_safe[i];
            }
            c->reinit = (uint8_t)1u;
        }
    }
    for (i = 0u; i < rc_np; ++i) {
        u[i] = c->u_hold[i];
    }
    if (st != NULL) {
        st->fault = fault;
        st->latched = c->fault_latch;
        st->count = c->fault_count;
        st->safe = (c->fault_run > rc_hold) ? (uint8_t)1u : (uint8_t)0u;
        for (i = 0u; i < rc_np; ++i) {
            st->saturated[i] = (fault == 0u) ? sat[i] : (uint8_t)0u;
        }
    }
}

static void rc_step(rc_inst_t *c, const rc_real_t r[], const rc_real_t y[], rc_real_t u[],
                    rc_status_t *st)
{
    if ((c == NULL) || (u == NULL)) {
        rc_arg_fault(u, st, RC_FAULT_ARG);
    } else if (c->magic != RC_MAGIC) {
        /* never initialized (or overwritten): safe output, the instance is not touched */
        rc_arg_fault(u, st, RC_FAULT_ARG | RC_FAULT_UNINIT);
    } else {
        rc_step_valid(c, r, y, u, st);
    }
}
