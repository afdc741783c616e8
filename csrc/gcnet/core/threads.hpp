#pragma once
// One process-wide default for the number of OpenMP threads, shared by every kernel and by
// Python (gcnet.set_num_threads): 0 means "all cores".

namespace gcnet {

// The most threads a call may ask for: far more than any machine's cores, far fewer than would
// exhaust the process (OpenMP aborts when it cannot create a thread).
constexpr int kMaxThreads = 1024;

void set_default_num_threads(int n);
int default_num_threads();
// The thread count a kernel should use: `requested` when positive, else the default; a count
// outside [0, kMaxThreads] is refused.
int resolve_num_threads(int requested);

}  // namespace gcnet
