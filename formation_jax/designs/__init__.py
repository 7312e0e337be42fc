"""The three formation-control designs of thesis Chapter 3."""
