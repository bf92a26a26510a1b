"""The closed probing loop and the live session's version of it."""
