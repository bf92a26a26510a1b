"""The graph's wire contract and what travels on it: topics, status records, message decoding and bags."""
