// SPDX-License-Identifier: MIT
// Copyright (c) 2026 surfelcore developers
//
// The machine's own ceiling for 1 -> 2 thread scaling of a ~20-40 ms OpenMP region, the size of
// make_surfels' KNN + PCA stage (see BENCHMARK.md, "Thread scaling"). Two kernels without shared
// memory traffic: throughput-bound (16 independent multiply-add chains per item: saturates a
// core's FP ports, so hyperthread siblings would not scale) and latency-bound (a dependent
// sqrt chain). Medians of 41 interleaved 1- and 2-thread runs.
//
//   g++ -O2 -fopenmp benchmarks/omp_ceiling.cpp -o /tmp/omp_ceiling && /tmp/omp_ceiling
#include <omp.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <vector>

namespace {

double throughput_bound(int threads) {
  const double t0 = omp_get_wtime();
  float acc = 0.0f;
#pragma omp parallel for num_threads(threads) reduction(+ : acc) schedule(static)
  for (long i = 0; i < 60000; ++i) {
    float a[16];
    for (int j = 0; j < 16; ++j) a[j] = static_cast<float>(i + j);
    for (int k = 0; k < 200; ++k) {
      for (float& v : a) v = v * 0.9999f + 0.5f;
    }
    for (float v : a) acc += v;
  }
  const double t = omp_get_wtime() - t0;
  if (acc == 42.0f) std::printf(" ");  // keep the work
  return t;
}

double latency_bound(int threads) {
  const double t0 = omp_get_wtime();
  double acc = 0.0;
#pragma omp parallel for num_threads(threads) reduction(+ : acc) schedule(dynamic, 256)
  for (long i = 0; i < 230000; ++i) {
    double x = static_cast<double>(i) * 1e-7;
    for (int k = 0; k < 40; ++k) x = x * 0.999 + std::sqrt(x + 1.0);
    acc += x;
  }
  const double t = omp_get_wtime() - t0;
  if (acc == 42.0) std::printf(" ");
  return t;
}

void report(const char* name, double (*kernel)(int)) {
  std::vector<double> one, two;
  for (int r = 0; r < 5; ++r) kernel(1), kernel(2);  // warm up
  for (int r = 0; r < 41; ++r) {
    one.push_back(kernel(1));
    two.push_back(kernel(2));
  }
  std::sort(one.begin(), one.end());
  std::sort(two.begin(), two.end());
  std::printf("%-17s 1 thread %6.2f ms, 2 threads %6.2f ms, scaling %.2fx\n", name,
              one[20] * 1e3, two[20] * 1e3, one[20] / two[20]);
}

}  // namespace

int main() {
  report("throughput-bound", throughput_bound);
  report("latency-bound", latency_bound);
  return 0;
}
