"""CasADi NLP backends: the lifted multiple-shooting transcription and the solvers (ipopt, fatrop, sqpmethod) on it."""
