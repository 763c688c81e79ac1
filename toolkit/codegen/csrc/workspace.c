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
    ws->q = carve(&c, Nn * NX * d);
    ws->Q = carve(&c, Nn * XX * d);
    ws->ql = carve(&c, Nn * NX * d);
    ws->Ql = carve(&c, Nn * XX * d);
    ws->ex = carve(&c, Nn);
    ws->r = carve(&c, Nn * NU * d);
    ws->R = carve(&c, (TK_R_CONST ? 1 : Nn) * UU * d);
    ws->P = carve(&c, (TK_P_ZERO ? 1 : Nn * UX) * d);
    ws->A = carve(&c, (TK_KINEMATIC ? 1 : Nn * XX) * d);
    ws->B = carve(&c, (TK_KINEMATIC ? 1 : Nn * NX * NU) * d);
    ws->rho = carve(&c, N1 * NR * d);
    ws->drho = carve(&c, N1 * NCA * NX * d);
    ws->rho_new = carve(&c, N1 * NR * d);
    ws->rho0 = carve(&c, NCA * d);
    ws->hF = carve(&c, (NI ? Nn * NI * NX : 1) * d);
    ws->hE = carve(&c, (NI ? Nn * NI * NU : 1) * d);
    ws->active = carve(&c, N1 * NR);
    ws->new_active = carve(&c, N1 * NR);
    ws->prev_active = carve(&c, N1 * NR);
    ws->violated = carve(&c, N1 * NR);
    ws->delta = carve(&c, N1 * NR * d);
    ws->chg = carve(&c, N1 * NR * d);
    ws->lam = carve(&c, N1 * NR * d);
    ws->nrow = carve(&c, Nn * sizeof(int));
    ws->rowidx = carve(&c, Nn * NR * sizeof(int));
    ws->rank = carve(&c, Nn * sizeof(int));
    ws->scale = carve(&c, Nn * NR * d);
    ws->Theta = carve(&c, Nn * NU * d);
    ws->Gamma = carve(&c, Nn * UX * d);
    ws->Z = carve(&c, Nn * UU * d);
    ws->pinv = carve(&c, Nn * NU * NR * d);
    ws->freeidx = carve(&c, Nn * NU * sizeof(int));
    ws->supp = carve(&c, Nn * NU * sizeof(int));
    ws->nsupp = carve(&c, Nn * sizeof(int));
    ws->sel = carve(&c, Nn);
    ws->proj_active = carve(&c, Nn * NR);
    ws->S = carve(&c, N1 * XX * d);
    ws->s = carve(&c, N1 * NX * d);
    ws->K = carve(&c, Nn * UX * d);
    ws->k = carve(&c, Nn * NU * d);
    ws->dx = carve(&c, N1 * NX * d);
    ws->du = carve(&c, Nn * NU * d);
    double **grid[] = {&ws->ps, &ws->pt, &ws->pl, &ws->pn, &ws->pds, &ws->pdt, &ws->pdl, &ws->pdn, &ws->pS,
                       &ws->pT, &ws->pa, &ws->pb, &ws->prp, &ws->pg, &ws->ts, &ws->tt, &ws->tl, &ws->tn};
    for (size_t g = 0; g < sizeof grid / sizeof grid[0]; ++g) *grid[g] = carve(&c, N1 * NR * d);
    ws->Qt = carve(&c, N1 * XX * d);
    ws->qv = carve(&c, N1 * NX * d);
    ws->Rt = carve(&c, Nn * UU * d);
    ws->rv = carve(&c, Nn * NU * d);
    ws->Kn = carve(&c, Nn * UX * d);
    ws->kn = carve(&c, Nn * NU * d);
    ws->ddx = carve(&c, N1 * NX * d);
    ws->ddu = carve(&c, Nn * NU * d);
    ws->ipdx = carve(&c, N1 * NX * d);
    ws->ipdu = carve(&c, Nn * NU * d);
    ws->ipK = carve(&c, Nn * UX * d);
    ws->tdx = carve(&c, N1 * NX * d);
    ws->tdu = carve(&c, Nn * NU * d);
    ws->Pq = carve(&c, (NI ? Nn * UX : 1) * d);
    ws->soc_K = carve(&c, Nn * UX * d);
    ws->soc_k = carve(&c, Nn * NU * d);
    ws->soc_delta = carve(&c, N1 * NR * d);
    ws->soc_e = carve(&c, N1 * NR * d);
    ws->soc_active = carve(&c, N1 * NR);
    ws->soc_new_active = carve(&c, N1 * NR);
    ws->mlam = carve(&c, (NI ? Nn * NI : 1) * d);
    ws->mlam_step = carve(&c, (NI ? Nn * NI : 1) * d);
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
