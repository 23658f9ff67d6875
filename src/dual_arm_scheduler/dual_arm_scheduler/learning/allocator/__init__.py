"""Attention-based RL task allocator: network (encoder, decoder, policy), PPO training, inference."""
