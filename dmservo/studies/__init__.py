"""The studies: the paper's reproduction (``paper``), sweeps over many runs (``sweep``), the sample
period study, the claims' shares and the stability margin, on the metrics and the in-process loop."""
