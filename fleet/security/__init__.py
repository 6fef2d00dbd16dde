"""The fleet's credentials (a CA, per-robot certificates, the model-signing key) and the router's
access control."""
