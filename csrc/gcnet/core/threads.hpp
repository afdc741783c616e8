#pragma once
// One process-wide default for the number of OpenMP threads, shared by every kernel and by
// Python (gcnet.set_num_threads): 0 means "all cores".

#include <cstddef>

namespace gcnet {

// The most threads a call may ask for: far more than any machine's cores, far fewer than would
// exhaust the process (OpenMP aborts when it cannot create a thread).
constexpr int kMaxThreads = 1024;

void set_default_num_threads(int n);
int default_num_threads();
// The thread count a kernel should use: `requested` when positive, else the default; a count
// outside [0, kMaxThreads] is refused.
int resolve_num_threads(int requested);
// At most `threads`, and no more than one per `items_per_thread` of the `items` to do (at least
// one). Each parallel region costs a fork and a join, and on a machine whose cores are busy
// with other processes a wait of up to a scheduler time slice for every thread it wakes: a
// small search split in two ran 5-10x slower there (13.5 instead of 1.8 ms for 1,000 queries on
// the verification's 3DMatch clouds) and saves a fraction of a millisecond on an idle one.
int threads_for_work(int threads, size_t items, size_t items_per_thread);

}  // namespace gcnet
