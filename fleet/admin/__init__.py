"""Fleet administration: the registry of homes and robots, consent, forgetting and retention."""
