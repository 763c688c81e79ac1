/* The workspace: its one allocation (tk_create, tk_destroy) and the configuration queries of ilqr.h. */
#include "core.h"

/* ------------------------------------------------------------------------------------------ */
/* workspace                                                                                  */

typedef struct {
    char *base;
    size_t off;
} carver;

static void *carve(carver *c, size_t bytes)
{
    size_t off = (c->off + 63) & ~(size_t)63;
    c->off = off + bytes;
    return c->base ? (void *)(c->base + off) : NULL;
}

static size_t layout(tk_workspace *ws, char *base, int N)
{
    carver c = {base, 0};
    size_t N1 = (size_t)N + 1, Nn = (size_t)N, d = sizeof(double);
    ws->xs = carve(&c, N1 * NX * d);
    ws->us = carve(&c, Nn * NU * d);
    ws->xs_new = carve(&c, N1 * NX * d);
    ws->us_new = carve(&c, Nn * NU * d);
    ws->model.q = carve(&c, Nn * NX * d);
    ws->model.Q = carve(&c, Nn * XX * d);
    ws->elastic.ql = carve(&c, Nn * NX * d);
    ws->elastic.Ql = carve(&c, Nn * XX * d);
    ws->elastic.ex = carve(&c, Nn);
    ws->model.r = carve(&c, Nn * NU * d);
    ws->model.R = carve(&c, (TK_R_CONST ? 1 : Nn) * UU * d);
    ws->model.P = carve(&c, (TK_P_ZERO ? 1 : Nn * UX) * d);
    ws->model.A = carve(&c, (TK_KINEMATIC ? 1 : Nn * XX) * d);
    ws->model.B = carve(&c, (TK_KINEMATIC ? 1 : Nn * NX * NU) * d);
    ws->model.rho = carve(&c, N1 * NR * d);
    ws->model.drho = carve(&c, N1 * NCA * NX * d);
    ws->rho_new = carve(&c, N1 * NR * d);
    ws->model.rho0 = carve(&c, NCA * d);
    ws->model.hF = carve(&c, (NI ? Nn * NI * NX : 1) * d);
    ws->model.hE = carve(&c, (NI ? Nn * NI * NU : 1) * d);
    ws->act.active = carve(&c, N1 * NR);
    ws->act.new_active = carve(&c, N1 * NR);
    ws->act.prev_active = carve(&c, N1 * NR);
    ws->act.violated = carve(&c, N1 * NR);
    ws->act.delta = carve(&c, N1 * NR * d);
    ws->lq.chg = carve(&c, N1 * NR * d);
    ws->lq.lam = carve(&c, N1 * NR * d);
    ws->proj.nrow = carve(&c, Nn * sizeof(int));
    ws->proj.rowidx = carve(&c, Nn * NR * sizeof(int));
    ws->proj.rank = carve(&c, Nn * sizeof(int));
    ws->proj.scale = carve(&c, Nn * NR * d);
    ws->proj.Theta = carve(&c, Nn * NU * d);
    ws->proj.Gamma = carve(&c, Nn * UX * d);
    ws->proj.Z = carve(&c, Nn * UU * d);
    ws->proj.pinv = carve(&c, Nn * NU * NR * d);
    ws->proj.freeidx = carve(&c, Nn * NU * sizeof(int));
    ws->proj.supp = carve(&c, Nn * NU * sizeof(int));
    ws->proj.nsupp = carve(&c, Nn * sizeof(int));
    ws->proj.sel = carve(&c, Nn);
    ws->proj.used = carve(&c, Nn * NR);
    ws->lq.S = carve(&c, N1 * XX * d);
    ws->lq.s = carve(&c, N1 * NX * d);
    ws->lq.K = carve(&c, Nn * UX * d);
    ws->lq.k = carve(&c, Nn * NU * d);
    ws->lq.dx = carve(&c, N1 * NX * d);
    ws->lq.du = carve(&c, Nn * NU * d);
    double **grid[] = {&ws->qp.ps, &ws->qp.pt, &ws->qp.pl, &ws->qp.pn, &ws->qp.pds, &ws->qp.pdt, &ws->qp.pdl, &ws->qp.pdn, &ws->qp.pS,
                       &ws->qp.pT, &ws->qp.pa, &ws->qp.pb, &ws->qp.prp, &ws->qp.pg, &ws->qp.ts, &ws->qp.tt, &ws->qp.tl, &ws->qp.tn};
    for (size_t g = 0; g < sizeof grid / sizeof grid[0]; ++g) *grid[g] = carve(&c, N1 * NR * d);
    ws->qp.Qt = carve(&c, N1 * XX * d);
    ws->qp.qv = carve(&c, N1 * NX * d);
    ws->qp.Rt = carve(&c, Nn * UU * d);
    ws->qp.rv = carve(&c, Nn * NU * d);
    ws->qp.Kn = carve(&c, Nn * UX * d);
    ws->qp.kn = carve(&c, Nn * NU * d);
    ws->qp.ddx = carve(&c, N1 * NX * d);
    ws->qp.ddu = carve(&c, Nn * NU * d);
    ws->qp.ipdx = carve(&c, N1 * NX * d);
    ws->qp.ipdu = carve(&c, Nn * NU * d);
    ws->qp.ipK = carve(&c, Nn * UX * d);
    ws->qp.tdx = carve(&c, N1 * NX * d);
    ws->qp.tdu = carve(&c, Nn * NU * d);
    ws->qp.Pq = carve(&c, (NI ? Nn * UX : 1) * d);
    ws->soc.K = carve(&c, Nn * UX * d);
    ws->soc.k = carve(&c, Nn * NU * d);
    ws->soc.delta = carve(&c, N1 * NR * d);
    ws->soc.e = carve(&c, N1 * NR * d);
    ws->soc.active = carve(&c, N1 * NR);
    ws->soc.new_active = carve(&c, N1 * NR);
    ws->model.mlam = carve(&c, (NI ? Nn * NI : 1) * d);
    ws->model.mlam_step = carve(&c, (NI ? Nn * NI : 1) * d);
    return c.off + 64;
}

size_t tk_workspace_bytes(int N)
{
    tk_workspace tmp;
    return sizeof(tk_workspace) + layout(&tmp, NULL, N);
}

tk_workspace *tk_create(int N)
{
    if (N < 1) return NULL;
    tk_workspace tmp;
    size_t bytes = layout(&tmp, NULL, N);
    /* one allocation: the struct, then the 64-byte aligned arrays. Zeroed by hand, which touches
     * every page here: a block above the allocator's mmap threshold (32 MB; N = 5000 with the
     * elastic QP's arrays) comes as untouched zero pages, and the solve would page-fault on them
     * (it doubled the time of the linearisation at N = 5000) */
    const size_t total = sizeof(tk_workspace) + bytes + 64;
    void *mem = NULL;
    if (posix_memalign(&mem, 64, total)) return NULL;
    char *block = mem;
    memset(block, 0, total);
    tk_workspace *ws = (tk_workspace *)block;
    char *base = block + sizeof(tk_workspace);
    base = (char *)(((size_t)base + 63) & ~(size_t)63);
    layout(ws, base, N);
    ws->N = N;
    return ws;
}

void tk_destroy(tk_workspace *ws) { free(ws); }
int tk_horizon(const tk_workspace *ws) { return ws->N; }
int tk_config_nq(void) { return TK_NQ; }
int tk_config_nx(void) { return TK_NX; }
int tk_config_nu(void) { return TK_NU; }
int tk_config_kinematic(void) { return TK_KINEMATIC; }
int tk_config_nc(void) { return TK_NC; }
int tk_config_ni(void) { return TK_NI; }
int tk_config_nobs(void) { return TK_NOBS; }
double tk_config_dt(void) { return TK_DT; }
int tk_config_p_zero(void) { return TK_P_ZERO; }
