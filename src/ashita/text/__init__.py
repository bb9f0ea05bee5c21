"""Text handling shared by every stage: the one vocabulary module (`vocab`: name normalisation,
singular and content stems, structure words) and, beside it, kinds and synonyms (`kinds`)."""
