"""Pure computation: no I/O (beyond reading an image), no asyncio. Arrays in, arrays out."""
