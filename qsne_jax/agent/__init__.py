"""The QSNE agent as pure JAX functions (paper 2.3-2.5).

  aggregate       725-d observation -> six normalised channels u (sectors, trimmed means, goal)
  pqc             statevector PQC: <Z> of RX encoding + L x (RX, RY, CNOT chain); parameter shift
  encoders        f_t by cfg.agent.encoder: pqc | mlp | fourier | none
  semantic        sector summary, trigger gate, situation key, simulated async LLM lookup
  semantic_cache  the .npz cache format (save_cache / load_cache)
  nn              dense, orthogonal init, LSTM cell
  policy          i_t = [f_t, e_t] -> LSTM -> policy / value / scan-decoder heads; act, unroll
"""
