/* The kernel network as CasADi external functions for the acados peer (benchmarks/peer_acados.py).
 *
 * Compiled (-O3 -march=native) after the CasADi-generated C of the feature function and vk's own
 * float32 network (vk/viability/compiled_network.c, the same source vk's MPC runs), so the peer's
 * phi is vk's phi, instruction for instruction.  The weights stay in the peer's numpy arrays:
 * vk_peer_net_init() receives their pointers (never copied into the source or the library).
 *
 * CasADi's external-function API (casadi/core/external.hpp):
 *   vk_peer_phi(z[15]) -> phi                 the value
 *   jac_vk_peer_phi(z[15], phi) -> dphi/dz     its Jacobian (1 x 15), which CasADi finds by the jac_ prefix
 * and acados' generated constraint code calls both when it linearises h(x_N).  The value call runs
 * one forward and one backward pass (vk_net_eval with a gradient) and keeps the gradient with its
 * input; the Jacobian call at the same input returns it without a second forward pass (at any
 * other input it evaluates).  Not thread-safe (one network state, as acados' solver is serial).
 */

static vk_net *vk_peer_net = 0;
static double vk_peer_z[15], vk_peer_g[15], vk_peer_phi_v;
static int vk_peer_have = 0;
long long vk_peer_forward_calls = 0, vk_peer_jac_hits = 0;

/* the network from pointers into the caller's arrays (kept alive by the caller); 0 on success */
int vk_peer_net_init(int nf, int width, int nhid, int act, int exp_out, int raw, const double *W0,
                     const double *c0, const float *const *W, const double *const *c, const double *wout,
                     double cout, double scale, double shift, long long fiw_n, long long fw_n) {
    if (vk_peer_net) vk_net_free(vk_peer_net);
    vk_peer_net = vk_net_create(nf, width, nhid, act, exp_out, raw, W0, c0, W, c, wout, cout, scale, shift,
                                fiw_n, fw_n);
    vk_peer_have = 0;
    return vk_peer_net ? 0 : 1;
}

static int vk_peer_eval_at(const double *z) {
    if (!vk_peer_net) return 1;
    if (vk_peer_have && memcmp(z, vk_peer_z, sizeof vk_peer_z) == 0) return 0;
    memcpy(vk_peer_z, z, sizeof vk_peer_z);
    vk_peer_phi_v = vk_net_eval(vk_peer_net, vk_peer_z, vk_peer_g);
    vk_peer_have = 1;
    vk_peer_forward_calls++;
    return 0;
}

/* CasADi sparsity patterns: [nrow, ncol, colind (ncol + 1), row (nnz)], dense here */
static const long long vk_sp_z[] = {15, 1, 0, 15, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14};
static const long long vk_sp_1[] = {1, 1, 0, 1, 0};
static const long long vk_sp_jac[] = {1, 15, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15,
                                      0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0};

long long vk_peer_phi_n_in(void) { return 1; }
long long vk_peer_phi_n_out(void) { return 1; }
const long long *vk_peer_phi_sparsity_in(long long i) { return i == 0 ? vk_sp_z : 0; }
const long long *vk_peer_phi_sparsity_out(long long i) { return i == 0 ? vk_sp_1 : 0; }
int vk_peer_phi_work(long long *sz_arg, long long *sz_res, long long *sz_iw, long long *sz_w) {
    *sz_arg = 1; *sz_res = 1; *sz_iw = 0; *sz_w = 0;
    return 0;
}

int vk_peer_phi(const double **arg, double **res, void *iw, double *w, int mem) {
    (void) iw; (void) w; (void) mem;
    if (vk_peer_eval_at(arg[0])) return 1;
    if (res[0]) res[0][0] = vk_peer_phi_v;
    return 0;
}

long long jac_vk_peer_phi_n_in(void) { return 2; }
long long jac_vk_peer_phi_n_out(void) { return 1; }
const long long *jac_vk_peer_phi_sparsity_in(long long i) { return i == 0 ? vk_sp_z : i == 1 ? vk_sp_1 : 0; }
const long long *jac_vk_peer_phi_sparsity_out(long long i) { return i == 0 ? vk_sp_jac : 0; }
int jac_vk_peer_phi_work(long long *sz_arg, long long *sz_res, long long *sz_iw, long long *sz_w) {
    *sz_arg = 2; *sz_res = 1; *sz_iw = 0; *sz_w = 0;
    return 0;
}

int jac_vk_peer_phi(const double **arg, double **res, void *iw, double *w, int mem) {
    (void) iw; (void) w; (void) mem;
    int hit = vk_peer_have && memcmp(arg[0], vk_peer_z, sizeof vk_peer_z) == 0;
    if (vk_peer_eval_at(arg[0])) return 1;
    vk_peer_jac_hits += hit;
    if (res[0]) memcpy(res[0], vk_peer_g, sizeof vk_peer_g);
    return 0;
}
