// Fixed-capacity ring buffer of numeric columns (one Float64Array per column; NaN = missing).

export class RingBuffer {
  /** `capacity` rows of the named `columns`. */
  constructor(capacity, columns) {
    this.capacity = capacity;
    this.columns = new Map(columns.map((name) => [name, new Float64Array(capacity)]));
    this.start = 0; // index of the oldest row
    this.length = 0;
  }

  /** Append one row: `row[name]` for each column (null, undefined or non-finite → NaN;
   * booleans → 1/0). The oldest row is overwritten when full. */
  push(row) {
    const index = (this.start + this.length) % this.capacity;
    for (const [name, data] of this.columns) {
      const value = row[name];
      data[index] = typeof value === "boolean" ? Number(value) : Number.isFinite(value) ? value : NaN;
    }
    if (this.length < this.capacity) this.length += 1;
    else this.start = (this.start + 1) % this.capacity;
  }

  /** Value of column `name` in row `i` (0 = oldest). */
  get(name, i) {
    return this.columns.get(name)[(this.start + i) % this.capacity];
  }

  /** The newest value of column `name`, or NaN when empty. */
  last(name) {
    return this.length ? this.get(name, this.length - 1) : NaN;
  }

  clear() {
    this.start = 0;
    this.length = 0;
  }
}
