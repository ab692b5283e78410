"""Front-ends: the `cascade` command line (one module per verb in tools/cli), plots,
benchmarks and the LASA evaluation."""
