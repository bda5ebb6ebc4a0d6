"""evonav: a runnable reproduction of EvoNav (evolutionary LLM reward design for crowd navigation)."""

__version__ = "0.1.0"
