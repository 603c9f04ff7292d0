"""The benchmarks: speed of the plant and the env (``plant``), of the local solvers (paper
Table 3, ``solver``), of the lane-parallel plant calls (``simd``), and the closed-loop
comparisons (``dnn_compare``); each prints figures and writes JSON."""
