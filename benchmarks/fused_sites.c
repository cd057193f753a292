/* Fused per-site work of a trial, for benchmarks/fused_sites.py: the slip projection of W and the
 * Kelvin relaxation of u and w in one pass over the sites.
 *
 * The same IEEE operations, on the same operands and in the same order, as the torch code
 * (torchcrack.slip.project, torchcrack.relaxation.relax) instead of some fifteen passes over
 * (B, N, 2) arrays; the benchmark checks it bit for bit against that code before timing it.
 * Built with -ffp-contract=off: a contracted a * b + c would round differently.
 * The one fused multiply-add is torch's own: torch.linalg.vector_norm over a contiguous pair
 * (x, y) is sqrt(fma(y, y, x * x)).
 *
 * Arrays are float64; every array may be strided (strides in elements, (B, N, 2) order).
 */
#include <math.h>
#include <stdint.h>

typedef struct {
    const double *p;
    int64_t sb, sn, sk;
} strided;

static inline double at(const strided *a, int64_t b, int64_t n, int64_t k) {
    return a->p[b * a->sb + n * a->sn + k * a->sk];
}

/* W_out, w_out and slipping are written only where any_slip (else the caller keeps W and w).
 * The outputs share one layout, given by (ob, on) for a site's pair (its two coordinates adjacent
 * or ok apart) and sb, sn for slipping. Sites outer, layers inner: in the solver's column layout
 * (U and the outputs, layer stride 1) the inner loop then runs along memory. */
void slip_relax(int64_t B, int64_t N,
                const double *U, int64_t Ub, int64_t Un, int64_t Uk,
                const double *W, int64_t Wb, int64_t Wn, int64_t Wk,
                const double *u, int64_t ub, int64_t un, int64_t uk,
                const double *w, int64_t wb, int64_t wn, int64_t wk,
                const double *kv, const double *limit, const double *phi,
                int any_slip, double tiny,
                double *W_out, double *u_out, double *w_out, int64_t ob, int64_t on, int64_t ok,
                uint8_t *slipping, int64_t sb, int64_t sn)
{
    const strided sU = {U, Ub, Un, Uk}, sW = {W, Wb, Wn, Wk}, su = {u, ub, un, uk}, sw = {w, wb, wn, wk};
    for (int64_t n = 0; n < N; n++) {
        const double k = kv[n];
        for (int64_t b = 0; b < B; b++) {
            const double p = phi[b], lim = limit[b];
            const int one = p == 1.0;
            const int64_t o = b * ob + n * on;
            const double Ux = at(&sU, b, n, 0), Uy = at(&sU, b, n, 1);
            double Wx = 0.0, Wy = 0.0;
            if (any_slip) {
                Wx = at(&sW, b, n, 0);
                Wy = at(&sW, b, n, 1);
                /* slip.pull: ((U - W) * k2 V) / (k2 V) */
                const double dx = ((Ux - Wx) * k) / k, dy = ((Uy - Wy) * k) / k;
                const double r = sqrt(fma(dy, dy, dx * dx));
                const int s = r >= lim;
                slipping[b * sb + n * sn] = (uint8_t)s;
                if (s) {
                    const double scale = lim / (r < tiny ? tiny : r);   /* clamp_min(tiny); NaN passes */
                    Wx = Ux - dx * scale;
                    Wy = Uy - dy * scale;
                }
                W_out[o] = Wx;
                W_out[o + ok] = Wy;
            }
            /* relaxation.relax: x + phi (target - x), exactly the target where phi == 1 */
            const double ux = at(&su, b, n, 0), uy = at(&su, b, n, 1);
            u_out[o] = one ? Ux : ux + p * (Ux - ux);
            u_out[o + ok] = one ? Uy : uy + p * (Uy - uy);
            if (any_slip) {
                const double wx = at(&sw, b, n, 0), wy = at(&sw, b, n, 1);
                w_out[o] = one ? Wx : wx + p * (Wx - wx);
                w_out[o + ok] = one ? Wy : wy + p * (Wy - wy);
            }
        }
    }
}

/* The per-triangle half, for the same benchmark: the strain product S X (scipy's CSR kernel sums
 * each row from 0 in its stored order), e1 from the modes as torchcrack.energy.e1 computes it, and
 * the candidates e1 >= threshold among live triangles (torchcrack.breaking.candidates).
 * X: (2N, B) contiguous; S: (3M, 2N) CSR, rows m, M + m, 2M + m the modes a, b, c of triangle m;
 * alive, e1, cand: (B, M) contiguous. */
void strain_e1(int64_t M, int64_t B, const int32_t *indptr, const int32_t *indices, const double *data,
               const double *X, const double *C, const double *mu, const uint8_t *alive,
               double half_kappa, double threshold, double *e1, uint8_t *cand)
{
    double mode[3][B];      /* a row's sums for every layer: stored entries outer, layers inner, as scipy */
    for (int64_t m = 0; m < M; m++) {
        for (int q = 0; q < 3; q++) {
            const int64_t row = q * M + m;
            if (B == 1) {       /* one layer: a plain dot product, no inner loop */
                double y = 0.0;
                for (int32_t jj = indptr[row]; jj < indptr[row + 1]; jj++)
                    y += data[jj] * X[indices[jj]];
                mode[q][0] = y;
                continue;
            }
            for (int64_t b = 0; b < B; b++)
                mode[q][b] = 0.0;
            for (int32_t jj = indptr[row]; jj < indptr[row + 1]; jj++) {
                const double a = data[jj], *x = X + (int64_t)indices[jj] * B;
                for (int64_t b = 0; b < B; b++)
                    mode[q][b] += a * x[b];
            }
        }
        for (int64_t b = 0; b < B; b++) {
            double vol = mode[0][b] + C[b];
            vol = vol * vol;
            vol = vol * half_kappa;
            double shear = mode[1][b] * mode[1][b];
            shear = shear + mode[2][b] * mode[2][b];
            const double e = vol + (0.5 * mu[b]) * shear;
            e1[b * M + m] = e;
            cand[b * M + m] = (uint8_t)(alive[b * M + m] && e >= threshold);
        }
    }
}
