// Top-k entries of each row and the row's log-sum-exp, in two passes over the row:
// the child slots of a decision node (actors/mcts/top_k_logsumexp.py).
//
// XLA FFI handler `TopKLogSumExp`:
//   logits  f32[B, M]
//   values  f32[B, K]  the K largest entries of each row, in XLA TopK's order: descending
//                      by the total order of floats (-0.0 < 0.0, NaN above +inf), ties
//                      broken by the lower index, so exactly what jax.lax.top_k returns;
//   indices s32[B, K]  their positions;
//   lse     f32[B]     log(sum_j exp(x_j - a)) + a, a = the row maximum (0 if it is not
//                      finite), as jax.nn.logsumexp (equal up to rounding, ~1e-6 relative).
//
// Pass 1 takes the maximum of K blocks of the row; the smallest of those K maxima is a
// lower bound of the K-th largest entry, so pass 2 only inserts entries at or above it
// into a sorted list of K (a few dozen of 4,672 for chess move logits), while it sums
// the exponentials. Both passes run on 8-wide vectors (GCC vector extensions).
#include <cmath>
#include <cstdint>
#include <cstring>
#include <vector>

#include "xla/ffi/api/ffi.h"

namespace ffi = xla::ffi;

namespace {

typedef float v8f __attribute__((vector_size(32)));
typedef int32_t v8i __attribute__((vector_size(32)));

inline v8f load8(const float* p) {
  v8f a;
  std::memcpy(&a, p, sizeof(a));
  return a;
}

inline uint32_t mask8(v8i c) {
#if defined(__AVX__)
  return __builtin_ia32_movmskps256((v8f)c);
#else
  uint32_t bits = 0;
  for (int j = 0; j < 8; ++j) bits |= (c[j] & 1u) << j;
  return bits;
#endif
}

// The total order XLA's TopK sorts by, as a signed integer key.
inline int32_t order_key(float v) {
  int32_t i;
  std::memcpy(&i, &v, sizeof(i));
  return i ^ ((i >> 31) & 0x7fffffff);
}

// exp(x) for x <= 0, 0 below -87.3 (so exp(-inf) = 0). Cephes' expf polynomial.
inline v8f exp_nonpositive(v8f x) {
  const float lo = -87.3f;
  v8i under = x < lo;
  x = under ? v8f{} + lo : x;
  v8f n = (x * 1.44269504088896341f + 12582912.0f) - 12582912.0f;  // round to nearest
  v8f r = x - n * 0.693359375f + n * 2.12194440e-4f;
  v8f p = v8f{} + 1.9875691500e-4f;
  p = p * r + 1.3981999507e-3f;
  p = p * r + 8.3334519073e-3f;
  p = p * r + 4.1665795894e-2f;
  p = p * r + 1.6666665459e-1f;
  p = p * r + 5.0000001201e-1f;
  p = p * r * r + r + 1.0f;
  v8i scale = (__builtin_convertvector(n, v8i) + 127) << 23;
  v8f y = p * (v8f)scale;
  return under ? v8f{} : y;
}

// Sorted insertion into the running top list (keys descending, equal keys in index order).
inline void insert(int32_t key, int32_t index, int64_t k, int64_t& filled, int32_t* keys,
                   int32_t* indices) {
  if (filled == k && key <= keys[k - 1]) return;
  int64_t pos = filled < k ? filled : k - 1;
  while (pos > 0 && keys[pos - 1] < key) {
    keys[pos] = keys[pos - 1];
    indices[pos] = indices[pos - 1];
    --pos;
  }
  keys[pos] = key;
  indices[pos] = index;
  if (filled < k) ++filled;
}

void one_row(const float* x, int64_t m, int64_t k, float* values, int32_t* indices, float* lse,
             int32_t* keys) {
  const float inf = __builtin_inff();
  const int64_t vectors = m / 8;
  // k blocks of whole vectors (one per vector if there are fewer than k vectors).
  const int64_t blocks = vectors >= k ? k : vectors;
  // Pass 1: block maxima -> a lower bound of the k-th largest entry, and the row maximum.
  float bound = inf, amax = -inf;
  v8i nan_lanes = {};
  for (int64_t b = 0; b < blocks; ++b) {
    const int64_t begin = b * vectors / blocks, end = (b + 1) * vectors / blocks;
    v8f block_max = v8f{} - inf;
    for (int64_t v = begin; v < end; ++v) {
      v8f a = load8(x + 8 * v);
      block_max = a > block_max ? a : block_max;
      nan_lanes |= a != a;
    }
    float bm = block_max[0];
    for (int j = 1; j < 8; ++j) bm = block_max[j] > bm ? block_max[j] : bm;
    bound = bm < bound ? bm : bound;
    amax = bm > amax ? bm : amax;
  }
  bool nan = mask8(nan_lanes) != 0;
  for (int64_t i = vectors * 8; i < m; ++i) {
    amax = x[i] > amax ? x[i] : amax;
    nan |= x[i] != x[i];
  }
  // Fewer than k blocks, or NaNs (they compare false): every entry is a candidate.
  if (blocks < k || nan) bound = -inf;
  const bool finite = !nan && std::isfinite(amax);
  const float shift = finite ? amax : 0.0f;
  // Pass 2: candidates into the top list; exponentials summed.
  int64_t filled = 0;
  v8f sum8 = {};
  for (int64_t v = 0; v < vectors; ++v) {
    v8f a = load8(x + 8 * v);
    if (finite) sum8 += exp_nonpositive(a - shift);
    uint32_t bits = mask8(!(a < bound));
    while (bits) {
      const int j = __builtin_ctz(bits);
      bits &= bits - 1;
      insert(order_key(x[8 * v + j]), static_cast<int32_t>(8 * v + j), k, filled, keys, indices);
    }
  }
  for (int64_t i = vectors * 8; i < m; ++i)
    insert(order_key(x[i]), static_cast<int32_t>(i), k, filled, keys, indices);
  float sum = 0.0f;
  if (finite) {
    for (int j = 0; j < 8; ++j) sum += sum8[j];
    for (int64_t i = vectors * 8; i < m; ++i) sum += std::exp(x[i] - shift);
  } else {  // +inf or NaN in the row, or all -inf: the plain formula gives inf / NaN / -inf
    for (int64_t i = 0; i < m; ++i) sum += std::exp(x[i] - shift);
  }
  *lse = std::log(sum) + shift;
  for (int64_t j = 0; j < k; ++j) values[j] = x[indices[j]];
}

ffi::Error TopKLogSumExpImpl(ffi::Buffer<ffi::F32> logits, ffi::ResultBuffer<ffi::F32> values,
                             ffi::ResultBuffer<ffi::S32> indices,
                             ffi::ResultBuffer<ffi::F32> lse) {
  const auto dims = logits.dimensions();
  if (dims.size() != 2 || values->dimensions().size() != 2)
    return ffi::Error(ffi::ErrorCode::kInvalidArgument, "TopKLogSumExp: logits must be [B, M]");
  const int64_t rows = dims[0], m = dims[1], k = values->dimensions()[1];
  if (k < 1 || k > m)
    return ffi::Error(ffi::ErrorCode::kInvalidArgument, "TopKLogSumExp: need 1 <= K <= M");
  std::vector<int32_t> keys(k);
  const float* x = logits.typed_data();
  for (int64_t r = 0; r < rows; ++r)
    one_row(x + r * m, m, k, values->typed_data() + r * k, indices->typed_data() + r * k,
            lse->typed_data() + r, keys.data());
  return ffi::Error::Success();
}

}  // namespace

XLA_FFI_DEFINE_HANDLER_SYMBOL(TopKLogSumExp, TopKLogSumExpImpl,
                              ffi::Ffi::Bind()
                                  .Arg<ffi::Buffer<ffi::F32>>()
                                  .Ret<ffi::Buffer<ffi::F32>>()
                                  .Ret<ffi::Buffer<ffi::S32>>()
                                  .Ret<ffi::Buffer<ffi::F32>>());
