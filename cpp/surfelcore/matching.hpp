// SPDX-License-Identifier: MIT
// Copyright (c) 2026 surfelcore developers
// The correspondence head's dual-softmax matching at inference (surfelcore.nn calls it without
// autograd on the CPU): the two softmaxes' normalisers and maxima of a score matrix in a few
// streaming passes, without the (rows, cols) probability matrices torch builds for them.
#pragma once

#include <cstddef>
#include <cstdint>

namespace surfelcore {

/// @brief The statistics of the dual softmax P = softmax_rows(S) * softmax_cols(S) of a
/// row-major score matrix `scores` (rows x cols, both >= 1), in the log domain, where
/// log P[i, j] = 2 S[i, j] - row_lse[i] - col_lse[j]:
///
///     row_lse[i]  = log sum_j exp(S[i, j])      col_lse[j]  = log sum_i exp(S[i, j])
///     best_col[i] = argmax_j P[i, j]            best_row[j] = argmax_i P[i, j]
///
/// (the first index on ties). Exponentials are a polynomial of float rounding (relative error
/// ~1e-7) for float and std::exp for double. Each value is summed in a fixed order whatever
/// `num_threads` (>= 1; splits rows, then columns), so the results do not depend on it. A NaN
/// score gives NaN normalisers (and the argmaxes are then unspecified), never a crash.
template <typename T>
void dual_softmax_maxima(const T* scores, std::size_t rows, std::size_t cols, T* row_lse,
                         T* col_lse, std::int64_t* best_col, std::int64_t* best_row,
                         int num_threads);

extern template void dual_softmax_maxima<float>(const float*, std::size_t, std::size_t, float*,
                                                float*, std::int64_t*, std::int64_t*, int);
extern template void dual_softmax_maxima<double>(const double*, std::size_t, std::size_t, double*,
                                                 double*, std::int64_t*, std::int64_t*, int);

}  // namespace surfelcore
