// One node's rows into a tree buffer: out[b, index] = rows[b] for out [B, N, ...].
//
// An XLA FFI handler for XLA:CPU (registered by actors/mcts/write_node.py). `out`
// aliases `buffer` (the custom call's operand_output_aliases), so the write is in
// place. Rows of at least kStreamMinBytes go out with non-temporal stores: the tree's
// embedding buffer (16 KB per node and root, up to ~1 GB) is written once per
// simulation at a node that will be read again only much later, so streaming the
// write past the cache keeps the network's weights and activations there and skips
// reading the destination lines first. `index` is clamped into [0, N - 1], as
// XLA's dynamic-update-slice does.

#include <cstdint>
#include <cstring>

#if defined(__AVX__)
#include <immintrin.h>
#endif

#include "xla/ffi/api/ffi.h"

namespace ffi = xla::ffi;

namespace {

constexpr size_t kStreamMinBytes = 4096;

void CopyRow(char* dst, const char* src, size_t n) {
#if defined(__AVX__)
  if (n >= kStreamMinBytes && n % 32 == 0 && reinterpret_cast<uintptr_t>(dst) % 32 == 0) {
    for (size_t i = 0; i < n; i += 32) {
      const __m256i v = _mm256_loadu_si256(reinterpret_cast<const __m256i*>(src + i));
      _mm256_stream_si256(reinterpret_cast<__m256i*>(dst + i), v);
    }
    return;
  }
#endif
  std::memcpy(dst, src, n);
}

ffi::Error WriteNodeImpl(ffi::AnyBuffer buffer, ffi::AnyBuffer rows,
                         ffi::Buffer<ffi::DataType::S32> index, ffi::Result<ffi::AnyBuffer> out) {
  const auto dims = out->dimensions();
  if (dims.size() < 2) {
    return ffi::Error(ffi::ErrorCode::kInvalidArgument, "write_node: buffer must be [B, N, ...]");
  }
  const int64_t batch = dims[0], nodes = dims[1];
  if (batch == 0 || nodes == 0) return ffi::Error::Success();
  char* dst = static_cast<char*>(out->untyped_data());
  if (dst != buffer.untyped_data()) {  // XLA did not alias: start from a copy
    std::memcpy(dst, buffer.untyped_data(), buffer.size_bytes());
  }
  const size_t row = rows.size_bytes() / static_cast<size_t>(batch);
  int64_t node = index.typed_data()[0];
  node = node < 0 ? 0 : (node >= nodes ? nodes - 1 : node);
  const char* src = static_cast<const char*>(rows.untyped_data());
  for (int64_t b = 0; b < batch; ++b) {
    CopyRow(dst + (static_cast<size_t>(b) * nodes + node) * row, src + static_cast<size_t>(b) * row,
            row);
  }
#if defined(__AVX__)
  _mm_sfence();  // the streamed rows are visible before XLA's next op reads them
#endif
  return ffi::Error::Success();
}

}  // namespace

XLA_FFI_DEFINE_HANDLER_SYMBOL(WriteNode, WriteNodeImpl,
                              ffi::Ffi::Bind()
                                  .Arg<ffi::AnyBuffer>()
                                  .Arg<ffi::AnyBuffer>()
                                  .Arg<ffi::Buffer<ffi::DataType::S32>>()
                                  .Ret<ffi::AnyBuffer>());
