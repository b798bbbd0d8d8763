// The isometry loss of the motion fit (drops_core.motion.losses), forward + hand-written backward.
//
// Plain C++17 + std::thread, no torch headers: compiled by the system C++ compiler into a small shared library and
// called through ctypes (drops_core.native; the Python side: drops_core.motion.isometry_kernel). All arrays are
// contiguous, row-major, allocated by torch.
//
//   x        [N, 3]   the posed means
//   anchors  [P]      anchor a is Gaussian anchors[a]
//   index    [P, k]   its neighbours (Gaussian ids)
//   weight   [P, k]   the pair weights
//   d0       [P, k]   the canonical distances
//   sum  = sum_{a, j} weight[a, j] * | d0[a, j] - || x[anchors[a]] - x[index[a, j]] || |
//
// Determinism: the forward sums fixed blocks of anchors in double and adds the block sums in order; the backward
// gives every output row to one thread (anchor rows through the anchors, neighbour rows through the pairs that end
// at that Gaussian: `in_offsets` [N + 1] delimits them in the arrays in_src (the pair's anchor Gaussian), in_weight
// and in_d0, in increasing pair order — stored in that order once, so that the backward reads them sequentially).
// The result does not depend on the thread count or the scheduling. Derivatives where the function has a kink are those of torch's autograd:
// d|u|/du = 0 at u = 0, and d||v||/dv = 0 at v = 0.

#include <algorithm>
#include <atomic>
#include <limits>
#include <cmath>
#include <cstdint>
#include <thread>
#include <vector>

namespace {

constexpr int64_t kBlock = 256;  // anchors per block of the forward sum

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

// The pair's coefficient c = w sign(dist - d0) / dist (0 at dist = 0) and difference v = x_i - x_j:
// the gradient of the pair's term is +c v for x_i and -c v for x_j.
template <typename T>
inline T pair_coef(const T* xi, const T* xj, T w, T d0, T v[3]) {
    v[0] = xi[0] - xj[0];
    v[1] = xi[1] - xj[1];
    v[2] = xi[2] - xj[2];
    T dist = std::sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2]);
    T u = dist - d0;
    T s = T(u > T(0)) - T(u < T(0));  // branch-free: the sign of u is random from pair to pair
    T inv = dist > T(0) ? T(1) / std::max(dist, std::numeric_limits<T>::min()) : T(0);
    return w * s * inv;
}

template <typename T>
double forward(int64_t P, int64_t k, const T* x, const int64_t* anchors, const int64_t* index, const T* weight,
               const T* d0, int nthreads) {
    int64_t nblocks = (P + kBlock - 1) / kBlock;
    std::vector<double> sums(nblocks, 0.0);
    parallel_for(nblocks, nthreads, [&](int64_t b) {
        double s = 0.0;
        int64_t a1 = std::min(P, (b + 1) * kBlock);
        for (int64_t a = b * kBlock; a < a1; ++a) {
            const T* xi = x + 3 * anchors[a];
            for (int64_t j = 0; j < k; ++j) {
                int64_t p = a * k + j;
                const T* xj = x + 3 * index[p];
                T v0 = xi[0] - xj[0], v1 = xi[1] - xj[1], v2 = xi[2] - xj[2];
                T dist = std::sqrt(v0 * v0 + v1 * v1 + v2 * v2);
                s += (double)(weight[p] * std::abs(d0[p] - dist));
            }
        }
        sums[b] = s;
    });
    double total = 0.0;
    for (double s : sums) total += s;
    return total;
}

// grad [N, 3] = scale * d sum / d x.
template <typename T>
void backward(int64_t N, int64_t P, int64_t k, const T* x, const int64_t* anchors, const int64_t* index,
              const T* weight, const T* d0, const int64_t* in_offsets, const int64_t* in_src, const T* in_weight,
              const T* in_d0, T scale, T* grad, int nthreads) {
    std::vector<double> anchor_grad(3 * P, 0.0);
    parallel_for((P + kBlock - 1) / kBlock, nthreads, [&](int64_t b) {
        int64_t a1 = std::min(P, (b + 1) * kBlock);
        for (int64_t a = b * kBlock; a < a1; ++a) {
            const T* xi = x + 3 * anchors[a];
            double g[3] = {0.0, 0.0, 0.0};
            for (int64_t j = 0; j < k; ++j) {
                int64_t p = a * k + j;
                T v[3];
                T c = pair_coef(xi, x + 3 * index[p], weight[p], d0[p], v);
                for (int d = 0; d < 3; ++d) g[d] += (double)(c * v[d]);
            }
            for (int d = 0; d < 3; ++d) anchor_grad[3 * a + d] = g[d];
        }
    });
    parallel_for((N + kBlock - 1) / kBlock, nthreads, [&](int64_t b) {
        int64_t n1 = std::min(N, (b + 1) * kBlock);
        for (int64_t n = b * kBlock; n < n1; ++n) {
            const T* xn = x + 3 * n;
            double g[3] = {0.0, 0.0, 0.0};
            for (int64_t q = in_offsets[n]; q < in_offsets[n + 1]; ++q) {
                T v[3];
                T c = pair_coef(x + 3 * in_src[q], xn, in_weight[q], in_d0[q], v);
                for (int d = 0; d < 3; ++d) g[d] -= (double)(c * v[d]);
            }
            for (int d = 0; d < 3; ++d) grad[3 * n + d] = (T)(g[d] * (double)scale);
        }
    });
    for (int64_t a = 0; a < P; ++a) {  // in anchor order: anchors may repeat
        for (int d = 0; d < 3; ++d) grad[3 * anchors[a] + d] += (T)(anchor_grad[3 * a + d] * (double)scale);
    }
}

}  // namespace

#define DROPS_EXPORT extern "C" __attribute__((visibility("default")))

#define DROPS_INSTANTIATE(T, SUF)                                                                        \
    DROPS_EXPORT double drops_isometry_forward_##SUF(int64_t P, int64_t k, const T* x,                   \
                                                     const int64_t* anchors, const int64_t* index,       \
                                                     const T* weight, const T* d0, int64_t nthreads) {   \
        return forward<T>(P, k, x, anchors, index, weight, d0, (int)nthreads);                           \
    }                                                                                                    \
    DROPS_EXPORT void drops_isometry_backward_##SUF(                                                     \
        int64_t N, int64_t P, int64_t k, const T* x, const int64_t* anchors, const int64_t* index,       \
        const T* weight, const T* d0, const int64_t* in_offsets, const int64_t* in_src,                  \
        const T* in_weight, const T* in_d0, double scale, T* grad, int64_t nthreads) {                   \
        backward<T>(N, P, k, x, anchors, index, weight, d0, in_offsets, in_src, in_weight, in_d0,        \
                    (T)scale, grad, (int)nthreads);                                                      \
    }

DROPS_INSTANTIATE(float, f32)
DROPS_INSTANTIATE(double, f64)

DROPS_EXPORT int drops_kernel_abi_version() { return 1; }
