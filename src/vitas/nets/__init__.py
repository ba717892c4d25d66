"""Neural network building blocks: vision / tactile encoders and the CVAE."""
