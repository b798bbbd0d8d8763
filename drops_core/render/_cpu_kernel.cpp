// CPU tile rasteriser for 3D Gaussian splatting (forward + hand-written backward).
//
// Plain C++17 + std::thread, no torch headers: it is compiled by g++ into a small
// shared library and called through ctypes (see _cpu_ext.py).  All arrays are
// contiguous, row-major, allocated by torch on the Python side.
//
// Conventions (scene / OpenCV): pixel (row i, col j) has its centre at (x=j, y=i).
// Per-camera Gaussian data is already projected:
//   xy     [C, N, 2]   2D means in pixels
//   conic  [C, N, 3]   (a, b, c) of the inverse 2D covariance; sigma = 0.5(a dx^2 + c dy^2) + b dx dy
//   opac   [C, N]      opacities
//   feat   [C, N, D]   features
//   depth  [C, N]      camera-space z
//   radii  [C, N, 2]   integer pixel half-extents of the 3.33-sigma box (0 = culled)
// Compositing semantics follow gsplat "classic":
//   alpha = min(0.999, o * exp(-sigma)); skip if sigma < 0 or alpha < 1/255;
//   stop the pixel (without this Gaussian) once T * (1 - alpha) <= 1e-4.

#include <algorithm>
#include <atomic>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <thread>
#include <vector>

namespace {

template <typename Fn>
void parallel_for(int64_t n, int nthreads, Fn&& fn) {
    if (nthreads <= 1 || n <= 1) {
        for (int64_t i = 0; i < n; ++i) fn(i);
        return;
    }
    std::atomic<int64_t> next(0);
    auto worker = [&]() {
        for (;;) {
            int64_t i = next.fetch_add(1);
            if (i >= n) break;
            fn(i);
        }
    };
    int nt = (int)std::min<int64_t>(nthreads, n);
    std::vector<std::thread> pool;
    pool.reserve(nt - 1);
    for (int t = 1; t < nt; ++t) pool.emplace_back(worker);
    worker();
    for (auto& th : pool) th.join();
}

// Inclusive range of tiles whose pixel centres can lie inside [m - r, m + r].
inline bool tile_range(double m, double r, int64_t size, int64_t ts, int64_t ntiles,
                       int64_t& t0, int64_t& t1) {
    if (!(r > 0.0) || !std::isfinite(m)) return false;
    double lo = std::ceil(m - r), hi = std::floor(m + r);
    lo = std::max(lo, 0.0);
    hi = std::min(hi, (double)(size - 1));
    if (lo > hi) return false;
    t0 = (int64_t)lo / ts;
    t1 = std::min((int64_t)hi / ts, ntiles - 1);
    return true;
}

template <typename T>
struct Consts {
    static constexpr T alpha_min = T(1) / T(255);
    static constexpr T alpha_max = T(0.999);
    static constexpr T t_min = T(1e-4);
};

// alpha of one Gaussian at one pixel; returns false when the Gaussian is skipped.
// Shared by forward and backward so both take identical decisions.
template <typename T>
inline bool eval_alpha(T a, T b, T c, T o, T thr, T dx, T dy, T& sigma, T& alpha, T& g) {
    sigma = T(0.5) * (a * dx * dx + c * dy * dy) + b * dx * dy;
    if (sigma < T(0) || sigma > thr) return false;  // thr: cheap conservative prefilter
    g = std::exp(-sigma);
    alpha = std::min(Consts<T>::alpha_max, o * g);
    return alpha >= Consts<T>::alpha_min;
}

template <typename T>
inline T prefilter_threshold(T o) {
    // o * exp(-sigma) < 1/255  <=>  sigma > log(255 o); keep a margin, the exact test follows.
    if (!(o > T(0))) return T(-1);
    return (T)(std::log(255.0 * (double)o) + 1e-3);
}

struct TileGeom {
    int64_t W, H, ts, ntx, nty;
};

template <typename T>
void bin_count(int64_t C, int64_t N, const T* xy, const int32_t* radii, const TileGeom& g,
               int64_t* counts /* [C, ntiles] */) {
    const int64_t ntiles = g.ntx * g.nty;
    for (int64_t c = 0; c < C; ++c) {
        int64_t* cnt = counts + c * ntiles;
        for (int64_t n = 0; n < N; ++n) {
            const int32_t* r = radii + (c * N + n) * 2;
            const T* m = xy + (c * N + n) * 2;
            int64_t x0, x1, y0, y1;
            if (!tile_range((double)m[0], (double)r[0], g.W, g.ts, g.ntx, x0, x1)) continue;
            if (!tile_range((double)m[1], (double)r[1], g.H, g.ts, g.nty, y0, y1)) continue;
            for (int64_t ty = y0; ty <= y1; ++ty)
                for (int64_t tx = x0; tx <= x1; ++tx) cnt[ty * g.ntx + tx] += 1;
        }
    }
}

// order [C, N]: Gaussian indices sorted front-to-back per camera.
template <typename T>
void bin_fill(int64_t C, int64_t N, const T* xy, const int32_t* radii, const int64_t* order,
              const TileGeom& g, const int64_t* offsets /* [C*ntiles + 1] */,
              int32_t* isect /* [total] */) {
    const int64_t ntiles = g.ntx * g.nty;
    std::vector<int64_t> cursor(ntiles);
    for (int64_t c = 0; c < C; ++c) {
        for (int64_t t = 0; t < ntiles; ++t) cursor[t] = offsets[c * ntiles + t];
        for (int64_t k = 0; k < N; ++k) {
            const int64_t n = order[c * N + k];
            const int32_t* r = radii + (c * N + n) * 2;
            const T* m = xy + (c * N + n) * 2;
            int64_t x0, x1, y0, y1;
            if (!tile_range((double)m[0], (double)r[0], g.W, g.ts, g.ntx, x0, x1)) continue;
            if (!tile_range((double)m[1], (double)r[1], g.H, g.ts, g.nty, y0, y1)) continue;
            for (int64_t ty = y0; ty <= y1; ++ty)
                for (int64_t tx = x0; tx <= x1; ++tx) isect[cursor[ty * g.ntx + tx]++] = (int32_t)n;
        }
    }
}

template <typename T>
struct TileBuf {
    std::vector<T> x, y, a, b, c, o, thr;
    void load(int64_t len, const int32_t* ids, const T* xy, const T* conic, const T* opac) {
        x.resize(len); y.resize(len); a.resize(len); b.resize(len); c.resize(len);
        o.resize(len); thr.resize(len);
        for (int64_t k = 0; k < len; ++k) {
            const int64_t n = ids[k];
            x[k] = xy[2 * n]; y[k] = xy[2 * n + 1];
            a[k] = conic[3 * n]; b[k] = conic[3 * n + 1]; c[k] = conic[3 * n + 2];
            o[k] = opac[n];
            thr[k] = prefilter_threshold(o[k]);
        }
    }
};

template <typename T>
void forward(int64_t C, int64_t N, int64_t D, const TileGeom& g, const T* xy, const T* conic,
             const T* opac, const T* feat, const T* depth, const int64_t* offsets,
             const int32_t* isect, T* out_feat /* [C,H,W,D] */, T* out_depth /* [C,H,W] */,
             T* out_T /* [C,H,W] */, int32_t* out_last /* [C,H,W] */, int nthreads) {
    const int64_t ntiles = g.ntx * g.nty;
    parallel_for(C * ntiles, nthreads, [&](int64_t job) {
        const int64_t cam = job / ntiles, tile = job % ntiles;
        const int64_t tyi = tile / g.ntx, txi = tile % g.ntx;
        const int64_t beg = offsets[job], len = offsets[job + 1] - beg;
        const int32_t* ids = isect + beg;
        const T* xy_c = xy + cam * N * 2;
        const T* conic_c = conic + cam * N * 3;
        const T* opac_c = opac + cam * N;
        const T* feat_c = feat + cam * N * D;
        const T* depth_c = depth + cam * N;
        TileBuf<T> buf;
        buf.load(len, ids, xy_c, conic_c, opac_c);
        std::vector<T> acc(D);
        const int64_t py0 = tyi * g.ts, py1 = std::min(py0 + g.ts, g.H);
        const int64_t px0 = txi * g.ts, px1 = std::min(px0 + g.ts, g.W);
        for (int64_t py = py0; py < py1; ++py) {
            for (int64_t px = px0; px < px1; ++px) {
                const int64_t pix = (cam * g.H + py) * g.W + px;
                std::fill(acc.begin(), acc.end(), T(0));
                T Tr = T(1), accd = T(0);
                int32_t last = 0;
                for (int64_t k = 0; k < len; ++k) {
                    T sigma, alpha, gg;
                    if (!eval_alpha(buf.a[k], buf.b[k], buf.c[k], buf.o[k], buf.thr[k],
                                    buf.x[k] - (T)px, buf.y[k] - (T)py, sigma, alpha, gg))
                        continue;
                    const T next_T = Tr * (T(1) - alpha);
                    if (next_T <= Consts<T>::t_min) break;
                    const T w = alpha * Tr;
                    const T* f = feat_c + (int64_t)ids[k] * D;
                    for (int64_t d = 0; d < D; ++d) acc[d] += w * f[d];
                    accd += w * depth_c[ids[k]];
                    Tr = next_T;
                    last = (int32_t)(k + 1);
                }
                T* of = out_feat + pix * D;
                for (int64_t d = 0; d < D; ++d) of[d] = acc[d];
                out_depth[pix] = accd;
                out_T[pix] = Tr;
                out_last[pix] = last;
            }
        }
    });
}

// Per-intersection gradient slots: [total, 7 + D] =
//   (d xy[2], d conic[3], d opac, d depth, d feat[D]); reduced into per-Gaussian grads after.
template <typename T>
void backward(int64_t C, int64_t N, int64_t D, const TileGeom& g, const T* xy, const T* conic,
              const T* opac, const T* feat, const T* depth, const int64_t* offsets,
              const int32_t* isect, const T* out_T, const int32_t* out_last,
              const T* g_feat /* [C,H,W,D] */, const T* g_depth /* [C,H,W] */,
              const T* g_T /* [C,H,W] */, T* slots /* [total, 7 + D] */,
              T* v_xy, T* v_conic, T* v_opac, T* v_depth, T* v_feat, int nthreads) {
    const int64_t ntiles = g.ntx * g.nty;
    const int64_t S = 7 + D;
    parallel_for(C * ntiles, nthreads, [&](int64_t job) {
        const int64_t cam = job / ntiles, tile = job % ntiles;
        const int64_t tyi = tile / g.ntx, txi = tile % g.ntx;
        const int64_t beg = offsets[job], len = offsets[job + 1] - beg;
        if (len == 0) return;
        const int32_t* ids = isect + beg;
        const T* xy_c = xy + cam * N * 2;
        const T* conic_c = conic + cam * N * 3;
        const T* opac_c = opac + cam * N;
        const T* feat_c = feat + cam * N * D;
        const T* depth_c = depth + cam * N;
        T* sl = slots + beg * S;
        TileBuf<T> buf;
        buf.load(len, ids, xy_c, conic_c, opac_c);
        const int64_t py0 = tyi * g.ts, py1 = std::min(py0 + g.ts, g.H);
        const int64_t px0 = txi * g.ts, px1 = std::min(px0 + g.ts, g.W);
        for (int64_t py = py0; py < py1; ++py) {
            for (int64_t px = px0; px < px1; ++px) {
                const int64_t pix = (cam * g.H + py) * g.W + px;
                const int32_t last = out_last[pix];
                if (last == 0) continue;
                const T* gf = g_feat + pix * D;
                const T gz = g_depth[pix];
                const T T_fin = out_T[pix];
                const T gT = g_T[pix] * T_fin;  // dL/dT_final * T_final
                T Tr = T_fin;                     // transmittance after Gaussian k
                T behind = T(0);                  // sum_{j>k} w_j (gf . f_j + gz z_j)
                for (int64_t k = last - 1; k >= 0; --k) {
                    T sigma, alpha, gg;
                    const T dx = buf.x[k] - (T)px, dy = buf.y[k] - (T)py;
                    if (!eval_alpha(buf.a[k], buf.b[k], buf.c[k], buf.o[k], buf.thr[k], dx, dy,
                                    sigma, alpha, gg))
                        continue;
                    const T one_m = T(1) - alpha;
                    Tr = Tr / one_m;  // transmittance before Gaussian k
                    const T w = alpha * Tr;
                    const int64_t n = ids[k];
                    const T* f = feat_c + n * D;
                    T* s = sl + k * S;
                    T gdot = gz * depth_c[n];
                    for (int64_t d = 0; d < D; ++d) {
                        gdot += gf[d] * f[d];
                        s[7 + d] += w * gf[d];
                    }
                    s[6] += w * gz;
                    // dL/dalpha
                    const T v_alpha = Tr * gdot - (behind + gT) / one_m;
                    behind += w * gdot;
                    if (buf.o[k] * gg <= Consts<T>::alpha_max) {
                        s[5] += v_alpha * gg;             // d alpha / d o = G
                        const T v_sigma = -v_alpha * alpha;  // d alpha / d sigma = -o G
                        s[0] += v_sigma * (buf.a[k] * dx + buf.b[k] * dy);
                        s[1] += v_sigma * (buf.b[k] * dx + buf.c[k] * dy);
                        s[2] += v_sigma * T(0.5) * dx * dx;
                        s[3] += v_sigma * dx * dy;
                        s[4] += v_sigma * T(0.5) * dy * dy;
                    }
                }
            }
        }
    });
    // Reduce slots into per-Gaussian gradients; parallel over cameras (disjoint outputs).
    parallel_for(C, nthreads, [&](int64_t cam) {
        const int64_t b0 = offsets[cam * ntiles], b1 = offsets[(cam + 1) * ntiles];
        for (int64_t i = b0; i < b1; ++i) {
            const int64_t n = cam * N + isect[i];
            const T* s = slots + i * S;
            v_xy[2 * n] += s[0]; v_xy[2 * n + 1] += s[1];
            v_conic[3 * n] += s[2]; v_conic[3 * n + 1] += s[3]; v_conic[3 * n + 2] += s[4];
            v_opac[n] += s[5];
            v_depth[n] += s[6];
            T* vf = v_feat + n * D;
            for (int64_t d = 0; d < D; ++d) vf[d] += s[7 + d];
        }
    });
}

}  // namespace

#define DROPS_EXPORT extern "C" __attribute__((visibility("default")))

#define DROPS_INSTANTIATE(T, SUF)                                                              \
    DROPS_EXPORT void drops_bin_count_##SUF(int64_t C, int64_t N, const T* xy,                 \
                                            const int32_t* radii, int64_t W, int64_t H,        \
                                            int64_t ts, int64_t* counts) {                     \
        TileGeom g{W, H, ts, (W + ts - 1) / ts, (H + ts - 1) / ts};                            \
        bin_count<T>(C, N, xy, radii, g, counts);                                              \
    }                                                                                          \
    DROPS_EXPORT void drops_bin_fill_##SUF(int64_t C, int64_t N, const T* xy,                  \
                                           const int32_t* radii, const int64_t* order,         \
                                           int64_t W, int64_t H, int64_t ts,                   \
                                           const int64_t* offsets, int32_t* isect) {           \
        TileGeom g{W, H, ts, (W + ts - 1) / ts, (H + ts - 1) / ts};                            \
        bin_fill<T>(C, N, xy, radii, order, g, offsets, isect);                                \
    }                                                                                          \
    DROPS_EXPORT void drops_forward_##SUF(                                                     \
        int64_t C, int64_t N, int64_t D, int64_t W, int64_t H, int64_t ts, const T* xy,        \
        const T* conic, const T* opac, const T* feat, const T* depth, const int64_t* offsets,  \
        const int32_t* isect, T* out_feat, T* out_depth, T* out_T, int32_t* out_last,          \
        int64_t nthreads) {                                                                    \
        TileGeom g{W, H, ts, (W + ts - 1) / ts, (H + ts - 1) / ts};                            \
        forward<T>(C, N, D, g, xy, conic, opac, feat, depth, offsets, isect, out_feat,         \
                   out_depth, out_T, out_last, (int)nthreads);                                 \
    }                                                                                          \
    DROPS_EXPORT void drops_backward_##SUF(                                                    \
        int64_t C, int64_t N, int64_t D, int64_t W, int64_t H, int64_t ts, const T* xy,        \
        const T* conic, const T* opac, const T* feat, const T* depth, const int64_t* offsets,  \
        const int32_t* isect, const T* out_T, const int32_t* out_last, const T* g_feat,        \
        const T* g_depth, const T* g_T, T* slots, T* v_xy, T* v_conic, T* v_opac, T* v_depth,  \
        T* v_feat, int64_t nthreads) {                                                         \
        TileGeom g{W, H, ts, (W + ts - 1) / ts, (H + ts - 1) / ts};                            \
        backward<T>(C, N, D, g, xy, conic, opac, feat, depth, offsets, isect, out_T, out_last, \
                    g_feat, g_depth, g_T, slots, v_xy, v_conic, v_opac, v_depth, v_feat,       \
                    (int)nthreads);                                                            \
    }

DROPS_INSTANTIATE(float, f32)
DROPS_INSTANTIATE(double, f64)

DROPS_EXPORT int drops_kernel_abi_version() { return 1; }
