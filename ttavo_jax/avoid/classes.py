"""The three avoidability classes (docs/avoidability.md), shared by the classifier
(``avoid.classify``) and the batched search (``avoid.many``)."""

AVOIDABLE, UNAVOIDABLE, UNDECIDED = "avoidable", "unavoidable", "undecided"
CLASSES = (AVOIDABLE, UNAVOIDABLE, UNDECIDED)
