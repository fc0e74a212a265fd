"""Studies built on a scene run (coupling.api): the refinement studies, the spectrum, the fit and the crosscheck."""
