"""Episodes from bags for learning: names and shapes (`features`), the decoded, memory-mapped cache
and normalisation statistics (`dataset`), and cached frozen-encoder features (`feature_cache`).
Imports vital.io."""
