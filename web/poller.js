// Repeats an async task at a fixed period without overlapping runs; stoppable.

/** Run `task()` now and then `periodMs` after each run ends, until the returned function is
 * called. `task` must handle its own errors (a rejection is swallowed after reporting it to
 * `onError`). */
export function every(periodMs, task, onError = () => {}) {
  let stopped = false;
  let timer = null;
  const run = async () => {
    try {
      await task();
    } catch (error) {
      onError(error);
    }
    if (!stopped) timer = setTimeout(run, periodMs);
  };
  run();
  return () => {
    stopped = true;
    clearTimeout(timer);
  };
}
