"""The tuning environment: filter model + observation + reward, batched over units."""
