"""Audio-visual HMMs: the visual HMM with its audio remap, the model bank, Viterbi kernels."""
