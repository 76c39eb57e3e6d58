"""A window for ``render_mode='human'``: shows the environment's RGB frames with pygame.

pygame is imported when the first window opens, so the environments need it only for
``render_mode='human'`` (``pip install pygame``). The window is the frame's size; its events
are pumped on every frame and ``close()`` closes it. Without a display SDL falls back to its
offscreen driver: nothing is shown and nothing fails.
"""

import os
import warnings


class Viewer:
    """One pygame window that shows (H, W, 3) uint8 frames at most ``fps`` times a second."""

    def __init__(self, title='highway_dqn', fps=5):
        self.title = title
        self.fps = fps
        self._screen = None
        self._clock = None

    def show(self, frame):
        """Draw ``frame`` into the window (opened, or resized, to its size) and wait for fps."""
        os.environ.setdefault('PYGAME_HIDE_SUPPORT_PROMPT', '1')
        with warnings.catch_warnings():
            # pygame 2.6 imports the deprecated pkg_resources.
            warnings.simplefilter('ignore', DeprecationWarning)
            import pygame
        height, width = frame.shape[:2]
        if self._screen is None or self._screen.get_size() != (width, height):
            pygame.display.init()
            pygame.display.set_caption(self.title)
            self._screen = pygame.display.set_mode((width, height))
            self._clock = pygame.time.Clock()
        pygame.event.pump()
        # surfarray indexes (x, y): the frame's transpose.
        pygame.surfarray.blit_array(self._screen, frame.transpose(1, 0, 2))
        pygame.display.flip()
        self._clock.tick(self.fps)

    def close(self):
        """Close the window."""
        if self._screen is not None:
            import pygame
            pygame.display.quit()
            self._screen = None
