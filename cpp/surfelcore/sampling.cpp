// SPDX-License-Identifier: MIT
// Copyright (c) 2026 surfelcore developers
#include "surfelcore/sampling.hpp"

#include <omp.h>

#include <algorithm>
#include <limits>
#include <numeric>

namespace surfelcore {

namespace {
std::uint64_t splitmix64(std::uint64_t x) {
  x += 0x9E3779B97F4A7C15ull;
  x = (x ^ (x >> 30)) * 0xBF58476D1CE4E5B9ull;
  x = (x ^ (x >> 27)) * 0x94D049BB133111EBull;
  return x ^ (x >> 31);
}
}  // namespace

std::vector<std::int64_t> farthest_point_sampling(const Points3f& points, std::size_t num_samples,
                                                  std::uint64_t seed, int num_threads) {
  const std::size_t m = points.size() / 3;
  std::vector<std::int64_t> picked;
  if (num_samples >= m) {
    picked.resize(m);
    std::iota(picked.begin(), picked.end(), std::int64_t{0});
    return picked;
  }
  picked.resize(num_samples);
  if (num_samples == 0) return picked;
  picked[0] = static_cast<std::int64_t>(splitmix64(seed) % m);

  // Every sample ends in a barrier: below ~64k points per thread the synchronisation costs more
  // than the distance updates it splits (and on an oversubscribed machine it costs 100x more).
  // The thread count never changes the result, so cap it by the work.
  constexpr std::size_t kPointsPerThread = 65536;
  const int nt = std::max(1, std::min(resolve_num_threads(num_threads),
                                      static_cast<int>(m / kPointsPerThread)));
  std::vector<float> min_d2(m, std::numeric_limits<float>::infinity());
  std::vector<float> best_d(static_cast<std::size_t>(nt));
  std::vector<std::int64_t> best_i(static_cast<std::size_t>(nt), -1);
  const auto nm = static_cast<std::ptrdiff_t>(m);
#pragma omp parallel num_threads(nt)
  {
    const auto tid = static_cast<std::size_t>(omp_get_thread_num());
    for (std::size_t s = 1; s < num_samples; ++s) {
      const float* last = points.data() + 3 * picked[s - 1];
      float bd = -1.0f;
      std::int64_t bi = -1;
      // Static schedule: thread t owns a contiguous range, ranges ordered by t.
#pragma omp for schedule(static)
      for (std::ptrdiff_t j = 0; j < nm; ++j) {
        const float* p = points.data() + 3 * j;
        const float dx = p[0] - last[0], dy = p[1] - last[1], dz = p[2] - last[2];
        const float d2 = dx * dx + dy * dy + dz * dz;
        float& md = min_d2[static_cast<std::size_t>(j)];
        if (d2 < md) md = d2;
        if (md > bd) {
          bd = md;
          bi = j;
        }
      }
      best_d[tid] = bd;
      best_i[tid] = bi;
#pragma omp barrier
#pragma omp single
      {
        float d = -1.0f;
        std::int64_t i = 0;
        for (std::size_t t = 0; t < best_d.size(); ++t) {
          if (best_i[t] >= 0 && best_d[t] > d) {  // strict: earlier (smaller-index) thread wins ties
            d = best_d[t];
            i = best_i[t];
          }
        }
        picked[s] = i;
      }
    }
  }
  return picked;
}

}  // namespace surfelcore
