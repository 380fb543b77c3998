import { describe, expect, it } from 'vitest';
import { Ring } from '../src/ring';

describe('Ring', () => {
  it('keeps records in order until full', () => {
    const r = new Ring(3, 2);
    r.push(1, 10);
    r.push(2, 20);
    expect(r.length).toBe(2);
    expect(r.get(0, 0)).toBe(1);
    expect(r.get(1, 1)).toBe(20);
    expect(r.last(0)).toBe(2);
  });

  it('overwrites the oldest when full and never grows', () => {
    const r = new Ring(3, 1);
    for (let i = 0; i < 10; i++) r.push(i);
    expect(r.length).toBe(3);
    expect([r.get(0), r.get(1), r.get(2)]).toEqual([7, 8, 9]);
    expect(r.column(0)).toEqual(new Float64Array([7, 8, 9]));
  });

  it('drops the oldest and finds a time by binary search', () => {
    const r = new Ring(8, 1);
    for (const t of [0, 1, 2, 3, 4, 5]) r.push(t);
    expect(r.lowerBound(2.5)).toBe(3);
    expect(r.lowerBound(-1)).toBe(0);
    expect(r.lowerBound(99)).toBe(6);
    r.dropOldest(r.lowerBound(2.5));
    expect(r.get(0)).toBe(3);
    expect(r.length).toBe(3);
    r.dropOldest(100);
    expect(r.length).toBe(0);
    expect(r.last()).toBeUndefined();
  });

  it('refuses an index out of range', () => {
    const r = new Ring(2);
    r.push(1);
    expect(() => r.get(1)).toThrow(RangeError);
  });
});
