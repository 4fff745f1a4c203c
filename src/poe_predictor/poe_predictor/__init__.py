"""Product-of-experts push prediction, baselines and simplified physics."""
