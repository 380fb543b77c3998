// Bounded ring buffers for traces and plot history: fixed capacity chosen up front, oldest
// entries overwritten, so a 2-hour session never grows memory. Pure, no DOM.

/** A ring of fixed-width numeric records (e.g. t, x, y) in one Float64Array. */
export class Ring {
  readonly capacity: number;
  readonly width: number;
  private readonly data: Float64Array;
  private start = 0;
  private count = 0;

  constructor(capacity: number, width = 1) {
    if (!(capacity >= 1) || !(width >= 1)) throw new Error('ring capacity and width must be >= 1');
    this.capacity = Math.floor(capacity);
    this.width = Math.floor(width);
    this.data = new Float64Array(this.capacity * this.width);
  }

  get length(): number {
    return this.count;
  }

  /** Appends one record (its fields in order); overwrites the oldest when full. */
  push(...fields: number[]): void {
    const slot = (this.start + this.count) % this.capacity;
    const base = slot * this.width;
    for (let k = 0; k < this.width; k++) this.data[base + k] = fields[k] ?? 0;
    if (this.count < this.capacity) this.count++;
    else this.start = (this.start + 1) % this.capacity;
  }

  /** Field `k` of the i-th record, oldest first (0 <= i < length). */
  get(i: number, k = 0): number {
    if (i < 0 || i >= this.count) throw new RangeError(`ring index ${i} out of 0..${this.count}`);
    return this.data[((this.start + i) % this.capacity) * this.width + k];
  }

  /** Field `k` of the newest record, or undefined when empty. */
  last(k = 0): number | undefined {
    return this.count === 0 ? undefined : this.get(this.count - 1, k);
  }

  /** Drops the `n` oldest records. */
  dropOldest(n: number): void {
    const m = Math.min(Math.max(0, Math.floor(n)), this.count);
    this.start = (this.start + m) % this.capacity;
    this.count -= m;
  }

  clear(): void {
    this.start = 0;
    this.count = 0;
  }

  /** Index of the first record whose field `k` is >= value, assuming the field never decreases
   * (a time column). Binary search; returns length when none is. */
  lowerBound(value: number, k = 0): number {
    let lo = 0;
    let hi = this.count;
    while (lo < hi) {
      const mid = (lo + hi) >> 1;
      if (this.get(mid, k) < value) lo = mid + 1;
      else hi = mid;
    }
    return lo;
  }

  /** The storage, for hot loops: record i (oldest first) starts at
   * `((start + i) % capacity) * width`. Read only. */
  raw(): { data: Float64Array; start: number; count: number } {
    return { data: this.data, start: this.start, count: this.count };
  }

  /** Field `k` of every record, oldest first, into `out` (resized copy when too short). */
  column(k: number, out?: Float64Array): Float64Array {
    const dst = out && out.length >= this.count ? out : new Float64Array(this.count);
    for (let i = 0; i < this.count; i++) dst[i] = this.data[((this.start + i) % this.capacity) * this.width + k];
    return dst;
  }
}
