"""Pre-training, the paper's first two stages: a novelty-filtered dataset of random policies (probe
states, action signatures, kNN novelty), then the behavioural autoencoder trained on it."""
