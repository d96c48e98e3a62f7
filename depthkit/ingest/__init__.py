"""Ingesters: each source kind brought into the store by one module."""
