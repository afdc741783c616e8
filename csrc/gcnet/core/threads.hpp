#pragma once
// One process-wide default for the number of OpenMP threads, shared by every kernel and by
// Python (gcnet.set_num_threads): 0 means "all cores".

namespace gcnet {

void set_default_num_threads(int n);
int default_num_threads();
// The thread count a kernel should use: `requested` when positive, else the default.
int resolve_num_threads(int requested);

}  // namespace gcnet
