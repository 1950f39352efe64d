// SPDX-License-Identifier: MIT
// Copyright (c) 2026 surfelcore developers
// Vector loops in a wheel built for the baseline x86-64: with GCC a function marked
// SURFELCORE_SIMD_CLONES is compiled twice, for the baseline and for x86-64-v3 (AVX2 + FMA),
// and the CPU's clone is picked at load time. Whether the two round alike depends on the file's
// contraction flags (CMakeLists.txt): each file says what its clones keep.
#pragma once

#include <cstddef>

#if defined(__x86_64__) && defined(__GNUC__) && !defined(__clang__)
#define SURFELCORE_SIMD_CLONES __attribute__((target_clones("arch=x86-64-v3", "default")))
#else
#define SURFELCORE_SIMD_CLONES
#endif

namespace surfelcore::simd {

/// The largest of v[0..n), n >= 1, in 8 lanes (a loop that vectorises inside a clone; the
/// maximum is exact in any order). A NaN entry may be skipped.
template <typename T>
inline T lane_max(const T* v, std::size_t n) {
  T lanes[8];
  for (int l = 0; l < 8; ++l) lanes[l] = v[0];
  std::size_t i = 0;
  for (; i + 8 <= n; i += 8) {
    for (int l = 0; l < 8; ++l) lanes[l] = v[i + l] > lanes[l] ? v[i + l] : lanes[l];
  }
  for (int l = 0; i < n; ++i, ++l) lanes[l] = v[i] > lanes[l] ? v[i] : lanes[l];
  T top = lanes[0];
  for (int l = 1; l < 8; ++l) top = lanes[l] > top ? lanes[l] : top;
  return top;
}

}  // namespace surfelcore::simd
