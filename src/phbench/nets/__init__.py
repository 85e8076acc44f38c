"""Stateless building blocks shared by every method: layers, encoder, RSSM, distributions."""
