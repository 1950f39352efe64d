// SPDX-License-Identifier: MIT
// Copyright (c) 2026 surfelcore developers
#pragma once

#include <omp.h>

#include <algorithm>
#include <cstddef>
#include <cstdint>
#include <memory>
#include <utility>
#include <vector>

namespace surfelcore::detail {

/// Below this many elements per thread, parallel loops of cheap work run on fewer threads.
constexpr std::size_t kMinPerThread = 65536;

/// Number of bits needed to store values 0..v (0 for v == 0).
inline int bit_width(std::uint64_t v) {
  int b = 0;
  while (v != 0) {
    ++b;
    v >>= 1;
  }
  return b;
}

/// @brief Stable parallel LSD radix sort of a[0..n) by bits [0, key_bits) of `key(element)`.
///
/// Each pass splits the array into one contiguous chunk per thread; a chunk's elements go to the
/// bucket offsets that follow every earlier digit and every earlier chunk of the same digit. The
/// sort is stable, so the result is the unique stable order and does not depend on the thread
/// count. Passes whose digit is the same for every element are skipped. `scratch` must hold n
/// elements; returns whichever of a and scratch holds the sorted result.
template <typename Elem, typename KeyFn>
Elem* radix_sort(Elem* a, Elem* scratch, std::size_t n, int key_bits, KeyFn key, int num_threads) {
  if (n < 2 || key_bits <= 0) return a;
  constexpr int kMaxDigitBits = 11;  // 2048 buckets: the histograms stay in L1
  const int passes = (key_bits + kMaxDigitBits - 1) / kMaxDigitBits;
  const int digit_bits = (key_bits + passes - 1) / passes;
  const std::size_t buckets = std::size_t{1} << digit_bits;
  const std::uint64_t mask = buckets - 1;
  // Small inputs are not worth the barriers (two per pass, each a possible wait for a thread
  // that the OS has descheduled).
  const int nt = static_cast<int>(std::max<std::size_t>(
      1, std::min<std::size_t>(static_cast<std::size_t>(num_threads), n / kMinPerThread)));
  std::vector<std::size_t> hist(static_cast<std::size_t>(nt) * buckets);
  Elem* src = a;
  Elem* dst = scratch;
  bool skip = false;
  const auto chunk = [n, nt](int c) {
    return n * static_cast<std::size_t>(c) / static_cast<std::size_t>(nt);
  };

  // Work is split by chunk, not by thread id, so a smaller team than asked for is still correct.
#pragma omp parallel num_threads(nt)
  {
    for (int pass = 0; pass < passes; ++pass) {
      const int shift = pass * digit_bits;
#pragma omp for schedule(static, 1)
      for (int c = 0; c < nt; ++c) {
        std::size_t* h = hist.data() + static_cast<std::size_t>(c) * buckets;
        std::fill(h, h + buckets, std::size_t{0});
        for (std::size_t i = chunk(c), e = chunk(c + 1); i < e; ++i) {
          ++h[(key(src[i]) >> shift) & mask];
        }
      }  // implicit barrier
#pragma omp single
      {
        // Exclusive prefix over (digit, chunk); a digit holding everything means a no-op pass.
        std::size_t offset = 0;
        skip = false;
        for (std::size_t d = 0; d < buckets; ++d) {
          std::size_t digit_total = 0;
          for (std::size_t u = 0; u < static_cast<std::size_t>(nt); ++u) {
            std::size_t& count = hist[u * buckets + d];
            const std::size_t c = count;
            count = offset + digit_total;
            digit_total += c;
          }
          if (digit_total == n) skip = true;
          offset += digit_total;
        }
      }  // implicit barrier
      if (!skip) {
#pragma omp for schedule(static, 1)
        for (int c = 0; c < nt; ++c) {
          std::size_t* h = hist.data() + static_cast<std::size_t>(c) * buckets;
          for (std::size_t i = chunk(c), e = chunk(c + 1); i < e; ++i) {
            dst[h[(key(src[i]) >> shift) & mask]++] = src[i];
          }
        }  // implicit barrier
#pragma omp single
        std::swap(src, dst);  // implicit barrier
      }
    }
  }
  return src;
}

/// A buffer of n trivially constructible elements left uninitialised (std::vector would zero
/// it first, which costs a full extra pass over memory that is overwritten anyway).
template <typename T>
struct RawBuffer {
  explicit RawBuffer(std::size_t n) : data(new T[n]) {}
  std::unique_ptr<T[]> data;
  T* get() const { return data.get(); }
};

}  // namespace surfelcore::detail
